"""Sweeps: wandb-format sweep files run offline (``mospa sweep run``), resumably, over several
workers, GPUs and machines, and gathered into one paper-style table (``mospa sweep report``); with seeds as replicates
(``run.seed``, ``--replicates N``) a row's runs are grouped over seeds and compared with a
reference row (Welch's t-test, Holm's correction).

The same files work with wandb's own controller: ``wandb sweep FILE`` then ``wandb agent ID``.
See docs/sweeps.md.
"""

from mospa.sweeps.summary import make_report, sweep_report_command
from mospa.sweeps.runner import sweep_run_command
from mospa.sweeps.spec import Run, Sweep, SweepError, expand, load, parse, replicate_axis, shard, with_replicates

__all__ = [
    "Run", "Sweep", "SweepError", "expand", "load", "make_report", "parse", "replicate_axis", "shard",
    "sweep_report_command", "sweep_run_command", "with_replicates",
]
