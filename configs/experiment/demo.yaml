# Small enough to train on the built-in synthetic data on 2 CPU cores in a few minutes.
defaults:
  - evaluator: demo
data:
  batch_size: 16
  # Diffusion on standardised motion: at this budget (90 steps) the reconstruction error of
  # sampled validation clips is ~0.13 m with it and ~0.8 m without.
  normalize_motion: true
  feature_parts: [mfcc, mfcc_delta, chroma_stft, onset, beats, rms, active]
# The reduced size applies to every model= choice (the baselines' own knobs below are read
# only by that model).
model:
  latent_dim: 128
  num_layers: 2
  num_heads: 4
  ff_dim: 256
  audio_hidden: 256
  dropout: 0.1
  lodge: {style_noise_dim: 64, num_primitives: 3}
  bailando: {base_layers: 2, head_layers: 2, vq_width: 64, code_dim: 64, codebook_size: 64, root_width: 32}
diffusion:
  steps: 1000
  sample_steps: 4
optim:
  lr: 5.0e-4
  lr_min: 5.0e-5
  ema_decay: 0.99
trainer:
  max_epochs: 30
  log_every_n_steps: 5
train:
  sample_every_n_epochs: 10
  sample_clips: 4
eval:
  repeats: 5
  batch_size: 16
