# EDGE / POPDG / LODGE: Adan (EDGE's betas (0.02, 0.08, 0.01) in the older 1 - decay
# convention), weight decay 0.02, constant learning rate (lr_min = lr), EMA 0.9999.
name: adan
lr: 2.0e-4
lr_min: 2.0e-4
weight_decay: 0.02
betas: [0.98, 0.92, 0.99]
ema_decay: 0.9999
use_ema: true
