# The paper's setting: batch 128, 6000 epochs, seed 1024; with model=mospa (the default) the
# 512-wide, 8-head, 4-layer denoiser, 1000 diffusion steps, AdamW 1e-4 cosine to 1e-5 and
# traj/rot weights raised to 3 from (1-based) epoch 5000. With model=edge|popdg|lodge|bailando
# the model file's own loss, diffusion and optimiser recipe replaces MOSPA's (its defaults list
# beats this one's), at the same batch and epoch budget.
# The release's protocol: the raw weights are sampled and scored (optim=paper: use_ema false;
# optim=paper_ema for the EMA), and `mospa run` scores the last checkpoint, as the release
# scores a fixed late one (run.score_checkpoint=last; best = the best train.monitor, which is
# val/loss_unweighted).
defaults:
  - model: mospa
  - diffusion: default
  - loss: paper
  - optim: paper
data:
  batch_size: 128
trainer:
  max_epochs: 6000
train:
  sample_every_n_epochs: 500
run:
  seed: 1024
  score_checkpoint: last
