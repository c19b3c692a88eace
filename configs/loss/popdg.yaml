# POPDG: EDGE's terms (velocity weight 0.2964, nine-joint foot skate 1000.942) plus the
# 0.01-weighted variational bound that trains the learned variance.
terms: [simple, velocity, fk, foot, vlb]
weights: {simple: 0.636, velocity: 0.2964, fk: 0.646, foot: 1000.942, vlb: 0.01}
schedule: []
foot_threshold: 0.01
