# x0-prediction Gaussian diffusion, cosine schedule, 1000 training steps (the release).
steps: 1000
schedule: cosine
predict: x0
sample_steps: 1000
sampler: ddpm
ddim_eta: 0.0
guidance: 1.0
clip: null
cond_drop: {audio: 0.1, ssl: 0.0, genre: 0.0}
