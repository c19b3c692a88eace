# experiment=demo trained for heard mode (mospa.generation.heard, issue 24: the ears rendered from the
# generated head). An experiment cannot pick another, so the demo recipe is repeated here
# (keep the two in step); the changes, each marked "heard:", are the held ears, the one-hop
# heard mode, the SSL dropout with guidance, the acceleration loss switched on late, the
# denoiser's low-pass output and a heavier root term: the best recipe of docs/heard.md's
# "Recipes tried" (heard mode, 100 unseen test clips of two data sets, 3 training seeds each:
# turn-toward 0.85, 0.74, 0.58 and 0.66, 0.65, 0.65 of the turning clips, joint speed about the
# root 1.1-1.3x the data's, acceleration 1.0-1.4x, APD / real 0.6-1.3). Its turn-toward is
# still below issue 24's 0.8.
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
  # heard: every training window is served with HELD EARS from its first frame: re-rendered
  # from the dry mono with the window's first head pose, and the SSL held from the same pose:
  # a listener that has not turned yet, what heard mode feeds in its one hop (sample.hop
  # below). Mirroring applies on top (after holding). Precomputed once in prepare_data (train
  # split, beside the feature cache). Half the windows held from k in {0, 60, 120, 180, 210}
  # turned on 0.19; every 30th frame with the 30-frame hop on 0.24 (docs/heard.md).
  ears_hold: 1.0
  ears_hold_frames: [0]
  # No SSL-only hold: a held-ear window already holds its SSL.
  ssl_hold: 0.0
  ssl_hold_start: 0.0
# heard: heard mode in one hop of the whole 240-frame window, from the initial pose.
sample:
  hop: 240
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
  # heard: the denoiser's x0 through a fixed Gaussian low-pass over frames (sigma 2.5 frames, part
  # of the network, trained through): no frame-to-frame jitter. Without it the limbs moved 4.8x
  # as fast about the root as the data's and accelerated 20x (100 test clips, seed 0); with it
  # 1.1-1.4x and 1.1-1.3x, and the turn toward the source did not suffer (docs/heard.md, session 26).
  output_lowpass: 2.5
diffusion:
  steps: 1000
  sample_steps: 4
  # heard: the SSL dropped on a quarter of the windows, and classifier-free guidance 2.5 at
  # sampling (its unconditional pass drops the audio and the SSL): 0.43 -> 0.67 turn-toward.
  cond_drop: {audio: 0.1, ssl: 0.25, genre: 0.0}
  guidance: 2.5
loss:
  # heard: the root term (the body's own path and heading) at weight 30, not 10. On 100 unseen
  # clips of two data sets, 3 training seeds each, heard mode turned toward the source on 0.72
  # and 0.65 of the turning clips (0.67 and 0.58 at 10), the seed-5 set's turning share and
  # APD / real came inside the issue's bounds, and the limbs still move like the data's
  # (docs/heard.md, session 27). The cost: heard FID 4.84 against 3.73 (seed-4242 set, worse on
  # every seed, within their spread). 100 was no better than 30 on the weak seed.
  # At 3x the steps (1485) weight 30 turned less on one seed of two (0.58 against 0.85; weight
  # 10 kept 0.76 / 0.79 there) with a far lower FID (1.48, 2.10): docs/heard.md, session 28.
  root_weight: 30.0
  # heard: the FK joints' acceleration against the data's (mospa.training.losses), against the
  # jitter guidance brings, SWITCHED ON LATE: off for the first two thirds, weight 2000 for the
  # last third (on from the start it rewards stillness: the turn of one seed in three
  # collapsed; switched on late, 3 of 3 seeds turn toward the source in heard mode, 0.71-0.81).
  # Given as a fraction of the run, so it stays the last third at any budget: epoch 23 of 33
  # here, epoch 67 of 99 at 3x the steps (epoch 23 would leave it on for 77 of 99).
  terms: [data, geo, foot, traj, rot, accel]
  weights: {accel: 0.0}
  schedule:
    - {fraction: 0.6667, weights: {accel: 2000.0}}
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
  # heard: scored in heard mode by default (mospa eval, mospa demo): the mode that hands the
  # model nothing of the ground truth's motion (eval.ssl=gt for the paper's protocol).
  ssl: heard
