# Small enough to train on the built-in synthetic data on 2 CPU cores in a few minutes.
defaults:
  - evaluator: demo
# The recipe is the one the learning benchmark found to learn the turn at a CPU budget
# (docs/learning.md); experiment=paper keeps the release's.
data:
  batch_size: 16
  # Diffusion on standardised motion, one std per part of the layout (per dimension, ~170
  # nearly still dimensions become unit-variance noise the loss weighs like the root's turn).
  normalize_motion: true
  motion_std: per_part
  # Every turn seen both ways: without it the model learned right turns only.
  mirror_augment: 0.5
  # The full ground-truth SSL track, as the release trains (data.ssl_hold 0). For a source
  # placed in the world (a closed loop: --source-world, eval.ssl=world, mospa live) train with
  # data.ssl_hold=1 data.ssl_hold_start=0.5 instead: turn-toward in the world 0.00 -> 0.90, but
  # FID 0.17 -> 6.06 (a stiller body; docs/world.md).
  feature_parts: [mfcc, mfcc_delta, chroma_stft, onset, beats, rms, active]
  synth:
    # 240 training windows: trained 600 steps, 160 windows (200 sequences) turned toward the
    # source on 0.76 of the unseen turning clips, 240 windows (the learning benchmark's set) on 1.00.
    sequences: 300
# The reduced size applies to every model= choice (the baselines' own knobs below are read
# only by that model).
model:
  latent_dim: 128
  num_layers: 2
  num_heads: 4
  ff_dim: 256
  audio_hidden: 256
  # Pre-norm and no dropout train at lr 3e-3; attention dropout 0 takes the fused kernel.
  norm_first: true
  dropout: 0.0
  attn_dropout: 0.0
  # MOSPA only: each frame's SSL and audio embedding (and the timestep and genre) also added to
  # that frame's motion token; the tokens stay where the release puts them.
  add_to_motion: [time, genre, ssl, audio]
  # MOSPA only: the sampled root path is integrated from the root velocity channel (the absolute
  # root channel's per-frame noise made the root jump metres between frames).
  root_from: velocity
  lodge: {style_noise_dim: 64, num_primitives: 3}
  bailando: {base_layers: 2, head_layers: 2, vq_width: 64, code_dim: 64, codebook_size: 64, root_width: 32}
diffusion:
  steps: 1000
  sample_steps: 4
# The release's five terms plus "root" (the body's own path: root position, rotation and
# velocity) at weight 10: in the 300-d mean the turn is 6 of 300 dims and, at high noise, the
# many dims no condition predicts drowned its gradient (docs/learning.md: turn-toward 0.05 ->
# 0.95 at the same budget).
# (loss.root_weight is read by MOSPA only, so model=edge keeps EDGE's own terms.)
loss:
  root_weight: 10.0
optim:
  lr: 3.0e-3
  lr_min: 1.0e-4
  warmup_steps: 100
  ema_decay: 0.99
trainer:
  # 300 sequences: 240 training windows, 15 steps an epoch, 495 steps.
  max_epochs: 33
  gradient_clip_val: 1.0
  log_every_n_steps: 5
train:
  sample_every_n_epochs: 10
  sample_clips: 4
eval:
  repeats: 3
  batch_size: 16
