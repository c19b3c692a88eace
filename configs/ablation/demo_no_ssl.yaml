# Ablation row "demo_no_ssl" (sweeps/ablation_demo.yaml): no SSL input at all, in training and
# sampling (model.use_ssl=false; cond_drop.ssl=1 would only drop it in training, and sampling
# would still feed it through weights never trained on it). experiment=demo adds the SSL
# embedding to the motion tokens, so its add_to_motion list loses ssl too.
model:
  use_ssl: false
  add_to_motion: [time, genre, audio]
