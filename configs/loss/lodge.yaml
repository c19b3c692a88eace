# LODGE's terms (REFERENCE 10). Global stage (primitives): 0.636 simple / 2.964 velocity /
# 0.636 FK / 10.942 foot. Local stage (the clip): 0.636 MSE / 2.964 velocity / 1 FK on
# root-relative joints / 20 foot; local_adv (0.01, hinge) counts only with
# model.lodge.discriminator=true. Each stage returns only its own terms.
terms: [global_simple, global_velocity, global_fk, global_foot, local_simple, local_velocity, local_fk, local_foot, local_adv]
weights:
  global_simple: 0.636
  global_velocity: 2.964
  global_fk: 0.636
  global_foot: 10.942
  local_simple: 0.636
  local_velocity: 2.964
  local_fk: 1.0
  local_foot: 20.0
  local_adv: 0.01
schedule: []
foot_threshold: 0.01
