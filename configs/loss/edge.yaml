# EDGE's four terms and weights (REFERENCE 10): simple (x0 MSE), velocity (frame differences
# of the non-contact channels), FK joint positions, foot skate (foot velocity where the
# model's own contact prediction > 0.95).
terms: [simple, velocity, fk, foot]
weights: {simple: 0.636, velocity: 2.964, fk: 0.646, foot: 10.942}
schedule: []
foot_threshold: 0.01
