# AdamW with a cosine decay from lr to lr_min over the run; EMA weights for sampling.
name: adamw
lr: 1.0e-4
lr_min: 1.0e-5
weight_decay: 0.0
betas: [0.9, 0.999]
ema_decay: 0.995
use_ema: true
