# A random search around the paper's setting. method: random works offline (mospa sweep run
# draws run_cap points, seeded by the sweep name and --seed, default 0); with a wandb server,
# switch to `method: bayes` and run `wandb sweep sweeps/hparams.yaml` + `wandb agent ID`
# (bayes needs wandb's controller: mospa sweep run refuses it).
#
# Each run trains a quarter of the paper's 6000 epochs: a search ranks settings; retrain the
# winner with experiment=paper. (loss=paper's raise of traj/rot at epoch 5000 is then never
# reached.) Numbers in YAML: write 3.0e-5, not 3e-5 (YAML reads 3e-5 as text).
#
# No selection on the test split: each point is `mospa train` (no test scoring) and runs are
# ranked on val/FID, the shared evaluator's FID of clips sampled from the VALIDATION split
# (train.evaluator; the first train.sample_clips clips, every train.sample_every_n_epochs and
# at the last epoch; the last value counts, as in a wandb summary). `mospa sweep report`
# names the chosen run and the one command that scores it on the test split.
name: hparams
description: random search over lr, dropout, condition dropout, guidance and two loss weights
program: mospa
command:
  - mospa
  - train
  - ${args_no_hyphens}
method: random
run_cap: 24
metric:
  name: val/FID
  goal: minimize
parameters:
  experiment:
    value: paper
  data:
    value: sam
  trainer:
    value: gpu
  trainer.max_epochs:
    value: 1500
  logger.wandb.mode:
    value: online
  # One evaluator for every run, so FID, R-precision and Diversity are measured in the same
  # embedding space on every row and machine. Train it once first (docs/sweeps.md):
  #   mospa train-evaluator data=sam data.root=data/SAM run.dir=runs/evaluator
  # (relative paths are taken from the folder the runner or agent starts in).
  evaluator.path:
    value: runs/evaluator/evaluator.ckpt
  # The same evaluator gives val/FID during training (the selection metric), on 128
  # validation clips (one batch of experiment=paper).
  train.evaluator:
    value: runs/evaluator/evaluator.ckpt
  train.sample_clips:
    value: 128
  optim.lr:
    distribution: log_uniform_values
    min: 3.0e-5
    max: 3.0e-4
  model.dropout:
    distribution: uniform
    min: 0.0
    max: 0.3
  # Audio dropped in training (the release: 0.1); guidance needs it above 0.
  diffusion.cond_drop.audio:
    distribution: uniform
    min: 0.05
    max: 0.3
  # Classifier-free guidance scale at sampling (1.0 = off).
  diffusion.guidance:
    distribution: uniform
    min: 1.0
    max: 3.0
  loss.weights.foot:
    distribution: log_uniform_values
    min: 0.3
    max: 3.0
  loss.weights.geo:
    distribution: log_uniform_values
    min: 0.3
    max: 3.0
