# experiment=demo trained for heard mode (mospa.generation.heard, issue 24: the ears rendered from the
# generated head). An experiment cannot pick another, so the demo recipe is repeated here
# (keep the two in step); the only changes are the data.ears_hold block at the end of data.
# Needs the built-in synthetic set (its heard/ dry mono sources; real SAM has none).
defaults:
  - evaluator: demo
data:
  batch_size: 16
  normalize_motion: true
  motion_std: per_part
  mirror_augment: 0.5
  feature_parts: [mfcc, mfcc_delta, chroma_stft, onset, beats, rms, active]
  synth:
    sequences: 300
  # Half the training windows are served with HELD EARS: re-rendered from the dry mono with the
  # ground-truth head before a hold frame k and frame k's head from k on, and the SSL held from
  # the same k: both inputs heard mode feeds for frames not generated yet. Mirroring applies on
  # top (after holding). Precomputed once in prepare_data (train split, beside the feature cache).
  ears_hold: 0.5
  # k = 0: heard mode's first hop; 210: its steady-state hop (sample.hop 30, sample.context 210).
  ears_hold_frames: [0, 60, 120, 180, 210]
  # No SSL-only hold: a held-ear window already holds its SSL from its own k, and a held SSL
  # over the ground-truth ears (which carry the turn) is an input heard mode never feeds. The
  # other half of the windows keep the ground-truth ears and SSL, as the release trains.
  ssl_hold: 0.0
  ssl_hold_start: 0.0
model:
  latent_dim: 128
  num_layers: 2
  num_heads: 4
  ff_dim: 256
  audio_hidden: 256
  norm_first: true
  dropout: 0.0
  attn_dropout: 0.0
  add_to_motion: [time, genre, ssl, audio]
  root_from: velocity
  lodge: {style_noise_dim: 64, num_primitives: 3}
  bailando: {base_layers: 2, head_layers: 2, vq_width: 64, code_dim: 64, codebook_size: 64, root_width: 32}
diffusion:
  steps: 1000
  sample_steps: 4
loss:
  root_weight: 10.0
optim:
  lr: 3.0e-3
  lr_min: 1.0e-4
  warmup_steps: 100
  ema_decay: 0.99
trainer:
  max_epochs: 33
  gradient_clip_val: 1.0
  log_every_n_steps: 5
train:
  sample_every_n_epochs: 10
  sample_clips: 4
eval:
  repeats: 3
  batch_size: 16
