# MOSPA's paper setting: AdamW 1e-4, cosine to 1e-5, no weight decay. The release keeps an
# EMA (0.995) but samples and scores the raw weights: use_ema false (the EMA copy is still
# kept in the checkpoint). optim=paper_ema samples and validates with the EMA instead.
name: adamw
lr: 1.0e-4
lr_min: 1.0e-5
weight_decay: 0.0
betas: [0.9, 0.999]
ema_decay: 0.995
use_ema: false
