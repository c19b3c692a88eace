# The paper's setting: 512 latent, 8 heads, 4 layers, 1000 steps, batch 128, 6000 epochs,
# AdamW 1e-4 cosine to 1e-5, traj/rot weights raised to 3 from epoch 5000.
defaults:
  - model: mospa
  - diffusion: default
  - loss: paper
data:
  batch_size: 128
model:
  latent_dim: 512
  num_heads: 8
  num_layers: 4
diffusion:
  steps: 1000
  sample_steps: 1000
optim:
  lr: 1.0e-4
  lr_min: 1.0e-5
  weight_decay: 0.0
trainer:
  max_epochs: 6000
train:
  sample_every_n_epochs: 500
run:
  seed: 1024
