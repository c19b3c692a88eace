# POPDG: EDGE's diffusion with a learned variance (iDDPM's learned_range; the VLB term trains
# it), music dropout 0.25, guidance 2, DDIM 50.
steps: 1000
schedule: cosine
predict: x0
variance: learned_range
sample_steps: 50
sampler: ddim
ddim_eta: 1.0
guidance: 2.0
clip: 1.0
cond_drop: {audio: 0.25, ssl: 0.25, genre: 0.25}
cond_drop_together: true
