# The paper's schedule: all 1; traj and rot raised to 3 from epoch 5000 of 6000.
terms: [data, geo, foot, traj, rot]
weights: {data: 1.0, geo: 1.0, foot: 1.0, traj: 1.0, rot: 1.0}
schedule:
  - epoch: 5000
    weights: {traj: 3.0, rot: 3.0}
foot_threshold: 0.01
