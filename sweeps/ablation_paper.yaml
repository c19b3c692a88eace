# The paper's ablations (Tables 3 and 4): one run per row, each changing exactly one thing of
# the full model (experiment=paper). A grid cannot say "one change at a time", so the rows are
# the values of one parameter, `ablation`, a config group merged at the root after the
# experiment: configs/ablation/<row>.yaml holds each row's change.
#
#   row           change                                        paper FID
#   full          -                                             7.981
#   latent256     model.latent_dim=256                          9.226
#   heads4        model.num_heads=4                             9.282
#   steps100      diffusion.steps=100, sample_steps=100         8.456
#   steps4        diffusion.steps=4, sample_steps=4             8.387
#   no_genre      model.mask_genre=true (genre 0 for all)       10.930
#   no_mfcc       data.feature_parts without mfcc, mfcc_delta   9.070
#   no_tempogram  data.feature_parts without tempogram          10.786
#
# The rows as the release built them: steps100 and steps4 are models TRAINED with 100 and 4
# diffusion steps (its --diffusion_steps), each sampled on its own fresh schedule without
# respacing; no_genre is its mask_genre (the token kept, every clip genre 0).
# Not paper rows, named apart (configs/ablation/): respaced100 / respaced4 (the full 1000-step
# model sampled on 100 / 4 respaced steps: score the full run's checkpoint with
# diffusion.sample_steps=100 / 4 rather than training it again) and no_genre_token (the genre
# token removed, model.use_genre=false).
# Every row is scored as experiment=paper says: the last checkpoint, raw weights. The metric
# is a validation one (what wandb shows; nothing is chosen among named rows).
#
# Offline:  mospa sweep run sweeps/ablation_paper.yaml --gpus 0,1 --out runs/sweeps data.root=/data/SAM
#           mospa sweep report runs/sweeps/ablation_paper
# wandb:    wandb sweep sweeps/ablation_paper.yaml   then   wandb agent ENTITY/PROJECT/SWEEP_ID
# (docs/sweeps.md). Each run is `mospa run` (train, then evaluate into <run.dir>/eval.json).
name: ablation_paper
description: MOSPA paper ablations (Tables 3 and 4), one change of the full model per run
program: mospa
command:
  - mospa
  - run
  - ${args_no_hyphens}
method: grid
metric:
  name: val/loss_unweighted
  goal: minimize
parameters:
  experiment:
    value: paper
  data:
    value: sam
  trainer:
    value: gpu
  # A wandb agent's runs must report to the server; `mospa sweep run` replaces this with
  # offline (or with $WANDB_MODE when that is online).
  logger.wandb.mode:
    value: online
  # One evaluator for every run, so FID, R-precision and Diversity are measured in the same
  # embedding space on every row and machine. Train it once first (docs/sweeps.md):
  #   mospa train-evaluator data=sam data.root=data/SAM run.dir=runs/evaluator
  # (relative paths are taken from the folder the runner or agent starts in).
  evaluator.path:
    value: runs/evaluator/evaluator.ckpt
  ablation:
    values: [full, latent256, heads4, steps100, steps4, no_genre, no_mfcc, no_tempogram]
