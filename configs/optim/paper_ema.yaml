# optim=paper with the EMA weights (0.995) used for validation, sampling and scoring: mospa's
# choice, not the release's (which keeps the EMA but uses the raw weights).
name: adamw
lr: 1.0e-4
lr_min: 1.0e-5
weight_decay: 0.0
betas: [0.9, 0.999]
ema_decay: 0.995
use_ema: true
