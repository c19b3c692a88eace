# The paper's Table 2: MOSPA and the four music-to-dance baselines adapted to spatial audio,
# each trained by the same loop on the same data and judged by the same evaluator. One run
# per method (`model=<name>`: each model file brings its own loss, diffusion and optimiser;
# docs/baselines.md). Each run is `mospa run`: train, then evaluate into <run.dir>/eval.json.
#
# Demo size on the built-in synthetic data (a few minutes per method on 2 CPU cores):
#   mospa sweep run sweeps/baselines.yaml --workers 2 --out runs/sweeps
#   mospa sweep report runs/sweeps/baselines
# Paper size on SAM (overrides after the file beat its values; train the evaluator first,
# docs/sweeps.md):
#   mospa sweep run sweeps/baselines.yaml --gpus 0,1 --out runs/sweeps experiment=paper \
#     data=sam data.root=/data/SAM trainer=gpu evaluator.path=runs/evaluator/evaluator.ckpt
#
# The report puts the paper's Table-2 FID beside each method, and adds the metrics the paper
# does not report: foot skating, PFC, penetration, and spatial correctness (approach
# agreement, facing error, the left/right swap test).
name: baselines
description: Table 2 - MOSPA, EDGE, POPDG, LODGE and Bailando on the same data, loop and evaluator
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
  model:
    values: [edge, popdg, lodge, bailando, mospa]
