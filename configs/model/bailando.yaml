# Bailando (CVPR 2022) adapted to spatial audio (mospa.baselines.bailando_module): two body-half
# VQ-VAEs (upper / lower, root-relative joint positions, root velocity), a three-stream GPT
# over [music; upper tokens; lower tokens], then actor-critic fine-tuning with a spatial reward.
# Paper sizes: GPT 768 wide, 12 heads, 6 base + 6 head layers, dropout 0.1; VQ-VAE width 512,
# codebooks 512 codes x 512 dims per half, time downsampled x8 (240 frames = 30 tokens).
# Stages: Bailando trains them as separate runs (VQ-VAE Adam 3e-5; GPT Adam 3e-4, step decay
# x0.1 late in its run; actor-critic 1e-5); here one run splits trainer.max_epochs 50/40/10.
defaults:
  - loss: bailando
  - optim: bailando
name: bailando
latent_dim: 768
num_heads: 12
dropout: 0.1
use_genre: true
use_ssl: true
stages:
  - {name: vqvae, fraction: 0.5, lr: 3.0e-5}
  - {name: gpt, fraction: 0.4, lr: 3.0e-4}
  - {name: actor_critic, fraction: 0.1, lr: 1.0e-5}
bailando:
  codebook_size: 512
  code_dim: 512
  vq_width: 512
  vq_depth: 3
  downsample: 8
  codebook_decay: 0.99
  dead_code_threshold: 1.0
  root_width: 128
  base_layers: 6
  head_layers: 6
  ac_sampling: greedy
  reward_beat: 1.0
  reward_face: 1.0
  beat_sigma: 2.0
  ik_iters: 0
