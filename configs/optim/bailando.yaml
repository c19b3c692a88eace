# Bailando: Adam, betas (0.5, 0.99), no weight decay, no EMA; each stage's lr comes from
# model.stages (3e-5 / 3e-4 / 1e-5). lr_min = lr: a constant rate (Bailando's GPT decays x0.1
# late in its own run; not reproduced).
name: adam
lr: 3.0e-4
lr_min: 3.0e-4
weight_decay: 0.0
betas: [0.5, 0.99]
ema_decay: 0.999
use_ema: false
