# Two tiny demo runs: the end-to-end check of the sweep machinery with the real `mospa run`
# (tests/test_sweeps.py, marked slow). A couple of minutes on a laptop CPU:
#   mospa sweep run sweeps/smoke.yaml --workers 2 --out runs/sweeps
#   mospa sweep report runs/sweeps/smoke
name: smoke
description: two demo-size runs (latent 32 and 48) on a small synthetic set
program: mospa
command:
  - mospa
  - run
  - ${args_no_hyphens}
method: grid
# A grid of named rows, not a search: nothing is chosen among them. The metric (shown by wandb)
# is a validation one, as every sweep's must be; each row scores the test split once.
metric:
  name: val/loss_unweighted
  goal: minimize
parameters:
  experiment:
    value: demo
  # Its own small synthetic set (16 sequences: 2 test clips), generated on first use.
  data.synth.dir:
    value: data/synthetic-smoke
  data.synth.sequences:
    value: 16
  data.batch_size:
    value: 4
  trainer.max_epochs:
    value: 2
  model.num_layers:
    value: 1
  model.ff_dim:
    value: 64
  model.audio_hidden:
    value: 64
  model.latent_dim:
    values: [32, 48]
  diffusion.sample_steps:
    value: 2
  # The tiny evaluator, trained once on this data (a lock keeps the two workers from both
  # training it) and cached beside the features.
  evaluator:
    value: demo
  evaluator.max_epochs:
    value: 4
  evaluator.recon_epochs:
    value: 2
  eval.repeats:
    value: 2
  eval.batch_size:
    value: 8
