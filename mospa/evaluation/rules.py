"""What a model that samples the synthetic rules exactly would score: the reaction numbers' ceiling.

The synthetic set draws each sequence's reaction at random from the reaction table
(:data:`mospa.synth.choreography.REACTION_TABLE`): a phone ahead-left turns the listener on
0.6 of draws and leaves it idle or looking around otherwise. Nothing a model hears tells which
draw the ground truth got, so a model that learned the data's distribution perfectly still
does not turn on every clip where the ground truth turned. :func:`rules_reference` measures
that: it redraws every test clip's reaction and motion ``draws`` times from the table (the
same sound, place and genre; :func:`mospa.synth.generate.redraw_motion`), and the mirrored
situation as many times, and scores them with the definitions of
:mod:`mospa.evaluation.metrics.reaction` against the ground truth's own turning clips:

- ``turn_toward``: over the clips whose ground truth turns by more than ``turn_deg``, the mean
  share of draws that turn by more than ``turn_deg`` toward the source: the expected
  turn-toward rate of a model that samples the rules;
- ``swap_mirror``: over the same clips, the chance that a draw and an independent draw of the
  mirrored situation turn by more than ``turn_deg`` in opposite directions
  (``sum_s P(s) P_mirrored(-s)``). The benchmark's swap test reuses the start noise of the
  original sample, so a model whose choice to turn rests on that noise can do better;
- ``turning_share``: over every clip, the mean share of draws that turn by more than
  ``turn_deg``;
- ``mode_turn_toward`` / ``mode_turning_share``: the same for a model that always does what
  most draws of the clip do (turn left, turn right, or stay within ``turn_deg``): what
  sharpening the distribution toward its mode, as guidance does, can reach;
- ``reproduced_deg``: the largest difference between the net yaw change of the set's own
  stream, redrawn, and the ground truth's: 0 up to float error when the set is the
  generator's (a set made by another version gives a large number, and then the row means
  little).

Only for a built-in synthetic set (its ``synthetic.json`` names seed, size and test split);
real SAM has no rules to redraw.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from mospa.evaluation.metrics.reaction import TURN_DEG, mirrored_turn, turns_toward, yaw_change_deg
from mospa.synth.generate import MOTION_FPS as SYNTH_FPS
from mospa.synth.generate import plan_dataset, read_meta, redraw_motion
from mospa.utils.progress import track

#: The row's label wherever it is printed.
RULES_LABEL = "the data's rules, redrawn"
RULES_HANDS = ("no model: each test clip's reaction and motion drawn again from the synthetic reaction table "
               "(the same sound, place and genre); the ceiling of a model that samples the data's own rules")


def _window_yaw(joints: Sequence[np.ndarray], start: int, frames: int, step: int) -> np.ndarray:
    """Net yaw change (degrees) of each 120-fps joint track over the served window."""
    win = np.stack([j[step * start: step * (start + frames): step] for j in joints])
    return yaw_change_deg(torch.from_numpy(win.astype(np.float64))).numpy()


def rules_reference(root: str | Path, ids: Sequence[str], starts: Sequence[int], frames: int,
                    gt_yaw_deg: Any, azimuth_deg: Any, *, draws: int = 20, fps: float = 30.0,
                    turn_deg: float = TURN_DEG, progress: bool = True) -> dict[str, Any]:
    """The reaction numbers of the synthetic rules redrawn, for the test windows ``(ids[i],
    starts[i])`` of ``frames`` frames at ``fps`` (see the module docstring for the keys).
    ``gt_yaw_deg`` and ``azimuth_deg`` (N,) are the ground truth's net yaw change and the
    source's azimuth at frame 0, as the model rows are scored. Also returns the per-clip draws
    (``yaw``, ``yaw_mirrored``: (N, draws) degrees) and ``draws``. Raises ValueError naming
    synthetic.json when ``root`` is not a built-in synthetic set or lacks an id."""
    meta = read_meta(root)
    path = Path(root) / "synthetic.json"
    if meta is None or "seed" not in meta or "sequences" not in meta:
        raise ValueError(f"{path}: missing or without seed and sequences; the rules can be redrawn only for a "
                         f"built-in synthetic set")
    if int(draws) < 1:
        raise ValueError(f"draws must be at least 1, got {draws}")
    step = SYNTH_FPS / float(fps)
    if abs(step - round(step)) > 1e-9:
        raise ValueError(f"fps {fps}: the synthetic motion's {SYNTH_FPS} fps is not a whole multiple of it")
    step = int(round(step))
    seed = int(meta["seed"])
    specs, _ = plan_dataset(int(meta["sequences"]), seed, meta.get("test_sequences"))
    by_id = {s.id: s for s in specs}
    missing = [i for i in ids if str(i) not in by_id]
    if missing:
        raise ValueError(f"{path}: its plan (seed {seed}, {meta['sequences']} sequences) has no clip ids "
                         f"{missing[:5]}{' ...' if len(missing) > 5 else ''}")
    gt = np.asarray(gt_yaw_deg, dtype=np.float64).reshape(-1)
    az = np.asarray(azimuth_deg, dtype=np.float64).reshape(-1)
    if not len(gt) == len(az) == len(ids) == len(starts):
        raise ValueError(f"ids, starts, gt_yaw_deg and azimuth_deg: lengths {len(ids)}, {len(starts)}, "
                         f"{len(gt)}, {len(az)} differ")
    own, yaw, yaw_m = [], [], []
    clips = list(zip(ids, starts))
    for seq_id, start in (track(clips, description="redrawing the rules", total=len(clips)) if progress
                          else clips):
        spec = by_id[str(seq_id)]
        drawn = redraw_motion(spec, seed, [None, *range(int(draws))])
        own.append(_window_yaw([drawn[0][1]], int(start), frames, step)[0])
        yaw.append(_window_yaw([j for _r, j in drawn[1:]], int(start), frames, step))
        mirrored = redraw_motion(spec, seed, range(int(draws)), mirror=True)
        yaw_m.append(_window_yaw([j for _r, j in mirrored], int(start), frames, step))
    yaw, yaw_m = np.stack(yaw), np.stack(yaw_m)
    # Counted with the metrics' own tests: each draw against the source's side, and every pair of
    # a draw and a mirrored draw for the swap.
    y, ym = torch.from_numpy(yaw), torch.from_numpy(yaw_m)
    a = torch.from_numpy(az)[:, None]
    toward = turns_toward(y, a, turn_deg).double().mean(dim=1).numpy()
    away = turns_toward(y, -a, turn_deg).double().mean(dim=1).numpy()
    swap = mirrored_turn(y[:, :, None], ym[:, None, :], turn_deg).double().mean(dim=(1, 2)).numpy()
    turning = np.abs(gt) > turn_deg
    share = (np.abs(yaw) > turn_deg).mean(axis=1)
    # The mode: the most common of turn left / turn right / stay (ties: stay, then toward the source).
    stay = 1.0 - share
    mode_turns = np.maximum((yaw > turn_deg).mean(axis=1), (yaw < -turn_deg).mean(axis=1)) > stay
    mode_toward = mode_turns & (toward > 0) & (toward >= away)

    def over_turning(x: np.ndarray) -> float:
        return float(x[turning].mean()) if turning.any() else float("nan")

    return {
        "clips": len(ids), "turning_clips": int(turning.sum()), "draws": int(draws),
        "turn_toward": over_turning(toward),
        "swap_mirror": over_turning(swap),
        "turning_share": float(share.mean()),
        "mode_turn_toward": over_turning(mode_toward.astype(np.float64)),
        "mode_turning_share": float(mode_turns.mean()),
        "reproduced_deg": float(np.abs(np.asarray(own) - gt).max()) if len(gt) else 0.0,
        "yaw": yaw, "yaw_mirrored": yaw_m,
    }


__all__ = ["RULES_HANDS", "RULES_LABEL", "rules_reference"]
