# The five terms of the release, all weighted 1, no schedule.
terms: [data, geo, foot, traj, rot]
weights: {data: 1.0, geo: 1.0, foot: 1.0, traj: 1.0, rot: 1.0}
schedule: []
foot_threshold: 0.01
