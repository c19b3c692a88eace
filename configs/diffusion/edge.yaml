# EDGE's diffusion: 1000 cosine steps, x0 prediction; DDIM 50 steps with eta 1 and x0 clamped
# to [-1, 1] (the representation is min-max normalised); whole-condition dropout 0.25 in
# training and guidance weight 2 with learned null conditions.
steps: 1000
schedule: cosine
predict: x0
variance: fixed_small
sample_steps: 50
sampler: ddim
ddim_eta: 1.0
guidance: 2.0
clip: 1.0
cond_drop: {audio: 0.25, ssl: 0.25, genre: 0.25}
cond_drop_together: true
