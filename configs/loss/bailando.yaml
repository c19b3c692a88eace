# Bailando's terms (mospa.baselines.bailando_module). VQ-VAE stage: L1 reconstruction, velocity and
# acceleration (weights 1), commitment 0.02, root-velocity head 1. GPT stage: cross-entropy of
# both halves. Actor-critic stage: actor and critic 1. ac_reward is only logged (not a term).
terms: [vq_rec, vq_vel, vq_acc, vq_commit, vq_root, gpt_ce, ac_actor, ac_critic]
weights: {vq_rec: 1.0, vq_vel: 1.0, vq_acc: 1.0, vq_commit: 0.02, vq_root: 1.0, gpt_ce: 1.0, ac_actor: 1.0, ac_critic: 1.0}
schedule: []
foot_threshold: 0.01
