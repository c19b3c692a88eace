# EVALUATED IN HEARD MODE (eval.ssl=heard): the model hears the mono source through its own
# generated head and closes the SSL loop itself; nothing of the ground truth's answer is handed to
# it (docs/heard.md). The numbers are heard-mode numbers, not the paper's protocol (eval.ssl=gt).
#
# The ablation at demo size, with seeds as replicates: the demo recipe trained for heard mode
# (experiment=heard_demo, make demo's, on the built-in synthetic set: 300 sequences, 30 test
# clips) and one change at a time, each row trained 3 times (run.seed 0, 1, 2: the replicate
# axis), 21 runs. Three seeds of one config gave FID 2.00, 0.52 and 0.06: a row's difference
# means something only against the spread of its seeds, so `mospa sweep report` groups each
# row's seeds (mean ± 95% t-interval over seeds) and marks the rows that differ from `full`
# (Welch's t-test at 0.05, Holm-corrected over the rows of each metric; docs/sweeps.md). The
# report of a clean run, and what it says: docs/ablation_demo.md.
#
# MEASURED TIME: 1 h 53 min 34 s wall for the 21 runs, --workers 2 on a 2-core CPU (54.5 GFLOP/s,
# torch matmul, 1 thread, 1024^2), with other jobs on one core for about 35 of those minutes;
# the runs sum to 3 h 47 min of worker time (docs/ablation_demo.md, "How it was made").
#
#   row           change of experiment=heard_demo                    file
#   full          -                                                  configs/ablation/full.yaml
#   demo_no_ssl   no SSL input at all, in training and sampling:      configs/ablation/demo_no_ssl.yaml
#                 model.use_ssl=false (so add_to_motion loses ssl)
#   no_genre      model.mask_genre=true (genre 0 for every clip)      configs/ablation/no_genre.yaml
#   demo_no_mfcc  data.feature_parts without mfcc, mfcc_delta         configs/ablation/demo_no_mfcc.yaml
#                 (the demo list; no_mfcc.yaml is the paper's list)
#   steps4        trained and sampled with 4 diffusion steps          configs/ablation/steps4.yaml
#   latent256     model.latent_dim=256 (capacity: demo has 128)       configs/ablation/latent256.yaml
#   control       the full model, logging every 7 steps instead of 5: configs/ablation/control.yaml
#                 a change that cannot matter (and another run name);
#                 a mark here is a false positive
#
# (heads4 is no row here: experiment=heard_demo already has 4 heads.)
#
# Reported beside FID / R-precision / Diversity / APD: the reaction metrics eval.json holds
# (turn_toward, turn_agreement, yaw_ratio, swap_mirror, turning_share, the per-genre
# speed_ordered and genre_speed_gap, and the genre swap: genre_swap_gap, genre_swap_faster,
# each clip generated as dull and as sensitive from the same noise): every metric of the model's
# row is a column.
#
# One evaluator for every row and seed (FID, R-precision and Diversity in one embedding space;
# the demo_no_mfcc row has other features, so the cached per-feature-set evaluator would differ).
# Train it once first, from the folder the sweep starts in:
#   mospa train-evaluator experiment=heard_demo run.dir=runs/evaluator-demo
# Offline (a few minutes a run on CPU):
#   mospa sweep run sweeps/ablation_demo.yaml --dry-run                  # the 21 runs, nothing started
#   mospa sweep run sweeps/ablation_demo.yaml --workers 2 --out runs/sweeps
#   mospa sweep report runs/sweeps/ablation_demo                         # reference row: full
# wandb: wandb sweep sweeps/ablation_demo.yaml, then wandb agent ENTITY/PROJECT/SWEEP_ID.
name: ablation_demo
description: demo-size ablation of experiment=heard_demo in heard mode (eval.ssl=heard), 7 rows x 3 seeds, rows compared with full
program: mospa
command:
  - mospa
  - run
  - ${args_no_hyphens}
method: grid
# Named rows, not a search: the metric (shown by wandb) is a validation one; nothing is chosen.
metric:
  name: val/loss_unweighted
  goal: minimize
parameters:
  # The demo recipe trained for heard mode (make demo's): experiment=demo, trained on the
  # full ground-truth SSL track, does not turn in heard mode at all (docs/heard.md).
  experiment:
    value: heard_demo
  # The last checkpoint, as make demo and the learning benchmark score it (the acceleration
  # term switches on at epoch 23 of 33, so the best validation loss is often an earlier one).
  run.score_checkpoint:
    value: last
  # A wandb agent's runs must report to the server; `mospa sweep run` replaces this with
  # offline (or with $WANDB_MODE when that is online).
  logger.wandb.mode:
    value: online
  evaluator.path:
    value: runs/evaluator-demo/evaluator.ckpt
  # The evaluation mode (see the header): heard.
  eval.ssl:
    value: heard
  ablation:
    values: [full, demo_no_ssl, no_genre, demo_no_mfcc, steps4, latent256, control]
  # The replicate axis (run.seed is it by default): each row once per seed.
  run.seed:
    values: [0, 1, 2]
