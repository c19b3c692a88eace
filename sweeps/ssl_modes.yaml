# Evaluation with and without the answer (issue 13): MOSPA and EDGE, each scored with the
# paper's protocol (eval.ssl=gt: every frame's ground-truth local source track, which already
# encodes the ground-truth turn) and with the source placed in the world (eval.ssl=world: the
# ground truth's world position, and the model closes the SSL loop itself, hop by hop;
# mospa.generation.world, settings sample.*). Each is trained with the release's full-track SSL
# (data.ssl_hold=0) and with the held-track augmentation a closed loop needs (data.ssl_hold=1:
# every training window sees the source from one frame's pose on, from the first frame for
# half of them, data.ssl_hold_start=0.5).
# The spatial columns of the report (turn toward, yaw ratio, swap mirror, approach agreement,
# facing error) are the comparison; the table's "SSL:" line names the mode.
#
# A grid of 8 runs (2 models x 2 modes x 2 trainings); each is `mospa run` (train, then
# evaluate into <run.dir>/eval.json), so a model is trained once per mode.
#   mospa sweep run sweeps/ssl_modes.yaml --workers 1 --out runs/sweeps
#   mospa sweep report runs/sweeps/ssl_modes
name: ssl_modes
description: MOSPA and EDGE scored with the ground-truth SSL track (gt) and with world-placed sources (world)
program: mospa
command:
  - mospa
  - run
  - ${args_no_hyphens}
method: grid
# Named rows, not a search: the metric (shown by wandb) is a validation one.
metric:
  name: val/loss_unweighted
  goal: minimize
parameters:
  experiment:
    value: demo
  model:
    values: [mospa, edge]
  eval.ssl:
    values: [gt, world]
  data.ssl_hold:
    values: [0.0, 1.0]
  data.ssl_hold_start:
    value: 0.5
