"""``mospa eval``: every metric of a trained model on the test split, with confidence intervals.

The test split is generated ``eval.repeats`` times, each with its own seeded generator, in
batches, at the configured step count and guidance. What is scored is ``eval.scoring``
(`mospa.evaluation.metrics.scoring`): by default (``fk``, the release's scoring) every motion, generated,
ground truth or reference row, is rebuilt by FK of its 6D rotations and root position on the
model's skeleton, and every metric and the evaluator's motion input use that vector; ``raw``
scores the network's own position and velocity channels. Foot skating is GMD's number
(``skating_ratio_gmd``); skating, penetration and floating measure heights from a floor
estimated from the ground truth (``eval.floor`` null) or given (``eval.floor``).

Per repeat every metric is computed once (R-precision with one seeded draw of pools,
Diversity with one seeded draw of pairs, FID of that repeat's motion against the test
motion); the table reports the mean over repeats and a 95% t-interval
(t_{0.975, R-1} std(ddof=1) / sqrt(R)). FID is also given pooled over every repeat's motion
at once.

Rows that make the table mean something (drawn from their own seeds, the same for every model
scored on a set, ``eval.reference_repeats`` times: by default the repeats but at least 30, as
they cost no sampling):

- **Real motion**: the test motion itself, a bootstrap resample of the test set per repeat
  (its FID is what resampling the real clips costs, not a floor: a model that nearly
  reproduces each clip scores below it; its R-precision is what a perfect model would get);
- **Random training motion**: for each test clip a random training window, whatever the audio;
- **Mean pose**: the mean training frame, held still;
- **model**: the checkpoint's samples.

Writes ``eval.json`` (``{"protocol", "scoring", "checkpoint", "floor", "evaluator", "rows":
[{"method", "metrics": {name: {"mean", "ci"}}}]}``), ``eval.md`` and ``eval.csv`` in the output
folder, and logs a wandb Table when a wandb run is active. The protocol line says whether the
dataset's ``ignore_list.txt`` was applied (the release applies none).
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import io
import json
import os
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from omegaconf import OmegaConf
from torch import Tensor

from mospa.config import compose, save_config
from mospa.config.schema import SSL_MODES  # noqa: F401  (the one list of eval.ssl values)
from mospa.data.audio import normalize_parts, recipe_options
from mospa.data.datamodule import SAMDataModule, cache_dir
from mospa.data.layout import GENRES, SPLITS, read_id_list, split_file
from mospa.data.motion import positions_from_vector
from mospa.evaluation.behaviour import (  # noqa: F401  (HEARD_*, SSL_HANDS, heard_reaction_eval: re-exported)
    HEARD_APPROXIMATION,
    HEARD_SIDE_FOLDER,
    SSL_HANDS,
    heard_generate_batched,
    heard_inputs,
    heard_reaction_eval,
    heard_renderer,
    stack_split,
    window_starts,
)
from mospa.evaluation.evaluator import check_compatible, load_evaluator, train_evaluator
from mospa.evaluation.metrics import (
    APD,
    MPJPE,
    PFC,
    ApproachAgreement,
    Diversity,
    FacingError,
    FootSkating,
    FrechetDistance,
    PenetrationFloating,
    RPrecision,
    SwapConsistency,
    estimate_floor,
)
from mospa.evaluation.metrics.reaction import genre_swap, reaction_summary
from mospa.evaluation.metrics.scoring import DESCRIPTIONS, check_scoring, scored_motion
from mospa.evaluation.metrics.spatial import mirror_audio_features, mirror_ssl, ssl_to_world
from mospa.evaluation.metrics.stats import mean_ci
from mospa.generation.sample import load_checkpoint
from mospa.generation.world import Hops, generate_world, world_sources
from mospa.training.module import build_skeleton_for_losses
from mospa.training.run import train
from mospa.utils.errors import EvaluationError  # noqa: F401  (mospa.evaluation.protocol.EvaluationError)
from mospa.utils.io import write_text_atomic
from mospa.utils.progress import track

LOWER_IS_BETTER = {"FID", "FID_pooled", "MPJPE", "MPJPE_root", "PA_MPJPE", "M_MPJPE", "foot_skating",
                   "foot_skating_inst", "PFC", "penetration_mm", "floating_mm", "facing_error_deg",
                   "swap_yaw_diff_deg"}


#: The reference row of real motion from the validation split (eval.held_out_real).
HELD_OUT_REAL = "Real motion (val split)"

def _scalar_dict(d: dict[str, Tensor]) -> dict[str, float]:
    return {k: float(v) for k, v in d.items() if torch.is_tensor(v) and v.dim() == 0}


SSL_DESCRIPTIONS = {
    "gt": "gt (each frame's ground-truth local source track, the paper's protocol; it encodes the ground-truth turn)",
    "world": "world (the ground truth's source placed in the world, {moving} of {n} clips moving; the model closes "
             "the loop: hops of {hop} frames, {context} of context, {refresh})",
    "heard": "heard (the clip's mono source placed in the world on its path, heard through the generated head; "
             "SSL closed-loop; nothing of the ground truth's motion; {moving} of {n} clips moving; ears rendered "
             "with the {renderer} renderer; hops of {hop} frames, {context} of context, {refresh}; {source})",
}
def _model_inputs(test: dict, ssl_mode: str) -> dict:
    """What the model's generate() is given of the stacked test split: in heard mode only the
    mono, the world path and the genre (never the ground truth's audio features, SSL or motion)."""
    if ssl_mode == "heard":
        return {k: test[k] for k in ("mono", "source_world", "genre")}
    return test


def _batched(fn: Callable[[dict], Tensor], data: dict, batch_size: int) -> Tensor:
    n = next(v for v in data.values() if torch.is_tensor(v)).shape[0]
    outs = []
    for a in range(0, n, batch_size):
        outs.append(fn({k: v[a:a + batch_size] for k, v in data.items() if torch.is_tensor(v)}))
    return torch.cat(outs)


class MetricSuite:
    """All metrics of one set of motions against the test set (one repeat).

    ``test["motion"]`` and the motions it is called with are the scored vectors (see
    `mospa.evaluation.metrics.scoring`). ``floor``: the ground height for skating, penetration and
    floating; None = ``eval.floor``, or when that is null estimated from ``test["motion"]``.
    """

    def __init__(self, cfg, evaluator, test: dict, source_world: Tensor, audio_emb: Tensor | None,
                 real_emb: Tensor | None, floor: float | None = None):

        self.cfg = cfg
        self.evaluator = evaluator
        self.test = test
        self.source_world = source_world
        self.audio_emb = audio_emb
        self.real_emb = real_emb
        self.floor, self.floor_source = floor_of(cfg, positions_from_vector(test["motion"].double()), floor)

    def __call__(self, motion: Tensor, seed: int, motion_emb: Tensor | None = None) -> dict[str, float]:
        if self.evaluator is not None and motion_emb is None:
            motion_emb = self.encode(motion)
        return {**self.fixed(motion, motion_emb), **self.seeded(motion_emb, seed)}

    def seeded(self, motion_emb: Tensor | None, seed: int) -> dict[str, float]:
        """The metrics that draw with ``seed``: R-precision's pools and Diversity's pairs (none
        without an evaluator)."""

        if self.evaluator is None:
            return {}
        e = self.cfg.eval
        out: dict[str, float] = {}
        n = motion_emb.shape[0]
        pool = min(e.pool_size, n)
        if pool > e.top_k:
            rp = RPrecision(top_k=e.top_k, protocol=e.rprecision, pool_size=pool, repeats=1, seed=seed)
            rp.update(self.audio_emb, motion_emb)
            out.update({k: v for k, v in _scalar_dict(rp.compute()).items()
                        if k.startswith("R@") and not k.endswith("_all")})
        dv = Diversity(pairs=min(e.diversity_pairs, n), repeats=1, seed=seed)
        dv.update(motion_emb)
        out["Diversity"] = _scalar_dict(dv.compute())["diversity"]
        return out

    def fixed(self, motion: Tensor, motion_emb: Tensor | None = None) -> dict[str, float]:
        """Every metric that is a function of the motion alone (FID from its embedding, when
        there is an evaluator): the same for every draw of a row whose motion does not change."""

        out: dict[str, float] = {}
        joints = positions_from_vector(motion.double())
        gt_joints = positions_from_vector(self.test["motion"].double())
        if self.evaluator is not None:
            if motion_emb is None:
                motion_emb = self.encode(motion)
            fid = FrechetDistance(motion_emb.shape[1])
            fid.update(self.real_emb, real=True)
            fid.update(motion_emb, real=False)
            out["FID"] = next(iter(_scalar_dict(fid.compute()).values()))
        apd = APD()
        apd.update(joints)
        out["APD"] = next(iter(_scalar_dict(apd.compute()).values()))
        for mode, name in (("global", "MPJPE"), ("root_relative", "MPJPE_root"), ("procrustes", "PA_MPJPE"),
                           ("mean", "M_MPJPE")):
            m = MPJPE(mode=mode)
            m.update(joints, gt_joints)
            out[name] = next(iter(_scalar_dict(m.compute()).values()))
        fs = FootSkating(ground=self.floor)
        fs.update(joints)
        skating = _scalar_dict(fs.compute())
        out["foot_skating"] = skating["skating_ratio_gmd"]  # GMD's number: feet 10, 11, two-part test
        out["foot_skating_inst"] = skating["skating_ratio"]  # joints 7, 8, 10, 11, instantaneous speed only
        pfc = PFC()
        pfc.update(joints)
        out["PFC"] = next(iter(_scalar_dict(pfc.compute()).values()))
        pf = PenetrationFloating(ground=self.floor)
        pf.update(joints)
        for k, v in _scalar_dict(pf.compute()).items():
            out[k if k.endswith("_mm") else f"{k}_mm"] = v
        fe = FacingError()
        fe.update(joints, self.source_world)
        for k, v in _scalar_dict(fe.compute()).items():
            out[k] = v
        aa = ApproachAgreement()
        aa.update(joints, gt_joints, self.source_world)
        for k, v in _scalar_dict(aa.compute()).items():
            out[k] = v
        # Does it turn toward the sound (mospa.evaluation.metrics.reaction): rates over the clips whose
        # ground truth turns by more than 20 degrees, and |turn| against the ground truth's.

        if "ssl" in self.test:
            react = reaction_summary(joints, gt_joints, self.test["ssl"], genre=self.test.get("genre"))
            for key in ("turn_toward", "turn_agreement", "yaw_ratio", "turning_share", "joint_speed", "joint_accel",
                        "speed_ordered", "genre_speed_gap"):
                if key in react:
                    out[key] = float(react[key])
        return out

    def encode(self, motion: Tensor) -> Tensor:
        with torch.no_grad():
            return _batched(lambda b: self.evaluator.encode_motion(b["motion"]), {"motion": motion, "audio": motion},
                            self.cfg.eval.batch_size).double()


def floor_of(cfg, gt_joints: Tensor, floor: float | None = None) -> tuple[float, str]:
    """(floor height, how it was found): ``floor`` if given, else ``eval.floor``, else the
    ``eval.floor_percentile``-th percentile of the ground truth's per-frame lowest foot joint."""

    e = cfg.eval
    if floor is None and e.get("floor") is not None:
        floor = float(e.floor)
    if floor is not None:
        return float(floor), "given (eval.floor)"
    q = float(e.get("floor_percentile", 5.0))
    return estimate_floor(gt_joints, q), f"estimated: {q:g}th percentile of the ground truth's lowest foot joint"


def ignore_list_note(dm, data_cfg) -> str:
    """Whether the dataset's ignore list left sequences out (the release applies none)."""

    name = data_cfg.get("ignore_list")
    if not name:
        return "ignore list not applied (data.ignore_list null, as the release)"
    root = getattr(dm, "root", None)
    path = Path(root) / name if root is not None else None
    if path is None or not path.is_file():
        return f"ignore list {name} applied, none in the dataset (nothing left out)"
    ignored = set(read_id_list(path))
    left = sum(1 for sp in SPLITS if split_file(Path(root), sp).is_file()
               for i in read_id_list(split_file(Path(root), sp)) if i in ignored)
    return (f"ignore list {name} applied: {left} listed sequence(s) left out of the splits "
            f"(the release applies none; data.ignore_list=null to keep them)")


def _checkpoint_info(checkpoint) -> dict | None:
    if checkpoint is None:
        return None
    if isinstance(checkpoint, (str, Path)):
        return {"path": str(checkpoint), "reason": None}
    info = dict(checkpoint)
    return {"path": str(info.get("path")) if info.get("path") is not None else None, "reason": info.get("reason"),
            **{k: v for k, v in info.items() if k not in ("path", "reason")}}


def _checkpoint_text(info: dict | None) -> str:
    if not info:
        return "not given"
    return f"{info.get('path')}" + (f" ({info['reason']})" if info.get("reason") else "")


def summarize_repeats(per_repeat: list[dict[str, float]], level: float = 0.95) -> dict[str, dict[str, float]]:

    keys = sorted({k for r in per_repeat for k in r})
    out = {}
    for k in keys:
        vals = [r[k] for r in per_repeat if k in r and np.isfinite(r[k])]
        if not vals:
            continue
        if len(vals) == 1:
            out[k] = {"mean": float(vals[0]), "ci": float("nan"), "n": 1}
        else:
            m, ci = mean_ci(vals, level=level, method="t")
            out[k] = {"mean": float(m), "ci": float(ci), "n": len(vals)}
    return out


def _table_markdown(result: dict) -> str:
    rows = result["rows"]
    keys = [k for k in result["metric_order"] if any(k in r["metrics"] for r in rows)]
    head = "| method | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys) + "\n"
    lines = []
    for r in rows:
        cells = []
        for k in keys:
            v = r["metrics"].get(k)
            if v is None:
                cells.append("-")
            elif np.isfinite(v.get("ci", float("nan"))):
                cells.append(f"{v['mean']:.3f} ± {v['ci']:.3f}")
            else:
                cells.append(f"{v['mean']:.3f}")
        lines.append(f"| {r['method']} | " + " | ".join(cells) + " |")
    refs = f" (reference rows {result['reference_repeats']})" if result.get("reference_repeats") else ""
    note = (f"\nProtocol: {result['protocol']}; {result['repeats']} repeats{refs}, mean ± 95% t-interval; "
            f"{result['clips']} test clips; sampling {result['sampling']}; evaluator {result['evaluator']}.\n")
    if "ssl" in result:
        note += f"SSL: {result['ssl']}.\n"
    if "scoring" in result:
        note += f"Scoring: {result['scoring']}.\n"
    if "floor" in result:
        f = result["floor"]
        note += f"Floor: y = {f['height']:.4f} m ({f['source']}); foot_skating is GMD's skating_ratio_gmd.\n"
    if "checkpoint" in result:
        note += f"Checkpoint: {_checkpoint_text(result['checkpoint'])}.\n"
    return head + "\n".join(lines) + "\n" + note


def _write_outputs(result: dict, out: Path) -> None:


    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "eval.json", json.dumps(result, indent=2))
    write_text_atomic(out / "eval.md", _table_markdown(result))
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["method", "metric", "mean", "ci", "protocol", "scoring", "checkpoint"])
    ckpt = _checkpoint_text(result.get("checkpoint"))
    for r in result["rows"]:
        for k, v in r["metrics"].items():
            w.writerow([r["method"], k, v["mean"], v["ci"], result["protocol"], result.get("scoring"), ckpt])
    write_text_atomic(out / "eval.csv", buf.getvalue())


def evaluator_datamodule(cfg, dm, evaluator):
    """A data module whose audio features are the evaluator's own parts.

    An ablation row that drops feature parts (no MFCC, no tempogram) is still scored by the
    one evaluator every row shares: its audio embedding is computed from the features that
    evaluator was trained on, the model sees its own."""

    want = evaluator.meta.get("feature_parts")
    if not want or list(normalize_parts(want)) == list(normalize_parts(list(cfg.data.feature_parts))):
        return dm
    data_cfg = cfg.data.copy()
    data_cfg.feature_parts = list(want)
    edm = SAMDataModule(data_cfg, cfg.body, validate=False)
    edm.prepare_data()
    edm.setup("test")
    return edm


def _scoring_skeleton(module, cfg):
    sk = getattr(module, "skeleton", None)
    if sk is not None:
        return sk

    return build_skeleton_for_losses(cfg.body)


def reference_repeats(e) -> int:
    """Draws of the reference rows: eval.reference_repeats, or null = eval.repeats but at
    least 30 (with 3, the Random row's FID was 1.3 ± 3.7 with one model's draws and 6.5 ± 1.4
    with another's on the same set; with 10, 3.91 ± 1.81 on the learning benchmark's set, as
    wide as the gap to a model's FID; 30 gave 4.46 ± 1.04). A draw costs a fraction of a
    second: only the Random row's suite runs whole, the others' seeded metrics alone."""
    value = e.get("reference_repeats")
    if value is None:
        return max(int(e.repeats), 30)
    if isinstance(value, bool) or int(value) != value or value < 2:
        raise EvaluationError(f"eval.reference_repeats={value!r}: give an integer >= 2 (a 95% interval needs two "
                              f"draws), or null for eval.repeats but at least 30")
    return int(value)


def evaluate(module, dm, evaluator, cfg, out: Path, progress: bool = True, evaluator_dm=None,
             checkpoint=None) -> dict:
    """Evaluate ``module`` (a trained MotionDiffusionModule) on ``dm``'s test split.

    ``evaluator_dm`` (default ``dm``) supplies the audio features the evaluator embeds.
    ``checkpoint``: the scored checkpoint, a path or ``{"path", "reason", ...}``, recorded in the
    table."""

    e = cfg.eval
    scoring = check_scoring(e.get("scoring", "fk"))
    skeleton = _scoring_skeleton(module, cfg)

    def score(m: Tensor) -> Tensor:
        return scored_motion(m, skeleton, scoring)

    t_start = time.perf_counter()
    timings = {"sampling": 0.0, "encoding": 0.0, "metrics": 0.0}
    test = stack_split(dm.datasets["test"], e.max_clips)
    # Metrics judge motion in metres; a data module with data.normalize_motion serves
    # standardised windows, so undo that for the ground truth and the reference rows.
    metres = (lambda m: dm.stats.denormalize(m).float()) if dm.stats is not None else (lambda m: m)
    test["motion"] = metres(test["motion"])
    n = test["motion"].shape[0]
    if n < 2:
        raise EvaluationError(f"the test split has {n} clip(s); evaluation needs at least 2")
    source_world = ssl_to_world(test["ssl"].double(), test["motion"].double())
    ssl_mode = str(e.get("ssl", "gt"))
    if ssl_mode not in SSL_MODES:
        raise EvaluationError(f"eval.ssl={ssl_mode!r}: choose one of {', '.join(SSL_MODES)} "
                              f"(gt: the ground-truth local track, the paper's; world: the source placed in the world; "
                              f"heard: the mono source heard through the generated head)")
    hops = moving = heard = None
    if ssl_mode in ("world", "heard"):

        hops = Hops.from_cfg(cfg)
    if ssl_mode == "world":

        test["source_world"], moving = world_sources(test["ssl"], test["motion"], float(e.get("static_tolerance", 0.05)))
    if ssl_mode == "heard":
        t0 = time.perf_counter()
        heard = heard_inputs(getattr(dm, "data_cfg", None) or cfg.data, cfg.body, test["id"],
                             window_starts(dm.datasets["test"], n), test["motion"].shape[1],
                             float(e.get("static_tolerance", 0.05)))
        test["mono"], test["source_world"], moving = heard["mono"], heard["source_world"], heard["moving"]
        timings["heard_inputs"] = time.perf_counter() - t0
    # The ground truth is scored like every prediction: under fk, its FK on the same skeleton.
    test["motion"] = score(test["motion"])
    audio_emb = real_emb = None
    if evaluator is not None:
        t0 = time.perf_counter()
        ev_test = test if evaluator_dm is None or evaluator_dm is dm else stack_split(evaluator_dm.datasets["test"], e.max_clips)
        ev_test = {**ev_test, "motion": test["motion"]}
        if ev_test["id"] != test["id"]:
            raise EvaluationError("the evaluator's features and the model's test clips differ in order or ids")
        with torch.no_grad():
            audio_emb = _batched(lambda b: evaluator.encode_audio(b["audio"], b["ssl"], b["genre"]), ev_test,
                                 e.batch_size).double()
            real_emb = _batched(lambda b: evaluator.encode_motion(b["motion"]), test, e.batch_size).double()
        timings["encoding"] += time.perf_counter() - t0
    suite = MetricSuite(cfg, evaluator, test, source_world, audio_emb, real_emb)
    steps = int(e.steps or cfg.diffusion.sample_steps)
    guidance = float(cfg.diffusion.guidance if e.guidance is None else e.guidance)
    sampler = e.sampler or cfg.diffusion.sampler

    def generate(batch: dict, gen: torch.Generator) -> Tensor:
        """The model's samples as they are scored."""
        if ssl_mode == "heard":
            return score(heard_generate_batched(module, batch, hops=hops, steps=steps, guidance=guidance,
                                                sampler=sampler, generator=gen, renderer=heard["renderer"],
                                                batch_size=e.batch_size))
        if ssl_mode == "world":

            m, _ = generate_world(module, batch["audio"], batch["source_world"], batch["genre"], hops=hops, steps=steps,
                                  guidance=guidance, sampler=sampler, generator=gen)
            return score(m.float())
        return score(module.generate(batch, generator=gen, steps=steps, guidance=guidance, sampler=sampler).float())

    train_ds = dm.datasets["train"]
    rows: dict[str, list[dict[str, float]]] = {"Real motion": [], "Random training motion": [], "Mean pose": [], "model": []}
    val_ds = None
    if e.get("held_out_real", False) and e.reference_rows:
        val_ds = dm.datasets.get("val")
        if val_ds is None or len(val_ds) == 0:
            raise EvaluationError("eval.held_out_real=true needs the validation split's windows, and the data module "
                                  "has none: set up its 'fit' stage (or a data split with val clips), or set "
                                  "eval.held_out_real=false")
        rows[HELD_OUT_REAL] = []

    def random_windows(ds, count: int, g: torch.Generator) -> Tensor:
        """``count`` windows of ``ds`` drawn with replacement, scored (as the data holds them,
        not as augmented)."""
        pick = torch.randint(0, len(ds), (count,), generator=g).tolist()
        if hasattr(ds, "motion_window"):
            return score(torch.stack([torch.from_numpy(ds.motion_window(i)) for i in pick]))
        return score(metres(torch.stack([ds[i]["motion"] for i in pick])))
    pooled_emb = []
    mean_frame = torch.from_numpy(np.concatenate([s.motion for s in dm.splits["train"]]).mean(0)).float()
    mean_pose = score(mean_frame.expand(1, test["motion"].shape[1], -1)).expand(n, -1, -1).clone()
    iterator = range(int(e.repeats))
    if progress:

        iterator = track(iterator, description=f"evaluating ({e.repeats} repeats)")
    swap = genre_effect = None
    for r in iterator:
        seed = int(e.seed) + r
        g = torch.Generator().manual_seed(seed)
        t0 = time.perf_counter()
        motion = _batched(lambda b: generate(b, g), _model_inputs(test, ssl_mode), e.batch_size)
        timings["sampling"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        emb = suite.encode(motion) if evaluator is not None else None
        timings["encoding"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        rows["model"].append(suite(motion, seed, emb))
        if emb is not None:
            pooled_emb.append(emb)
        timings["metrics"] += time.perf_counter() - t0
        if r == 0 and e.swap_test:
            t0 = time.perf_counter()
            if ssl_mode == "heard":  # the world path mirrored, the mono unchanged (the head renders the ears)
                mirrored = _model_inputs(test, ssl_mode)
                mirrored = {**mirrored, "source_world": mirror_ssl(mirrored["source_world"])}
            else:
                mirrored = {**test, "audio": mirror_audio_features(test["audio"], list(cfg.data.feature_parts)),
                            "ssl": mirror_ssl(test["ssl"])}
            if ssl_mode == "world":  # the world source mirrored (the frame-0 pose is canonical, facing +z)
                mirrored["source_world"] = mirror_ssl(test["source_world"])
            # the same start noise as this repeat's own samples, mirrored conditions
            g2 = torch.Generator().manual_seed(seed)
            flipped = _batched(lambda b: generate(b, g2), mirrored, e.batch_size)
            timings["sampling"] += time.perf_counter() - t0

            sc = SwapConsistency()
            sc.update(positions_from_vector(motion.double()), positions_from_vector(flipped.double()))
            swap = _scalar_dict(sc.compute())

            swap["swap_mirror"] = reaction_summary(
                positions_from_vector(motion.double()), positions_from_vector(test["motion"].double()), test["ssl"],
                mirrored_joints=positions_from_vector(flipped.double()))["swap_mirror"]
        if r == 0 and e.genre_swap_test:
            # Every clip once as dull and once as sensitive, the same start noise as this
            # repeat's samples: the genre's effect on each clip against itself.
            t0 = time.perf_counter()
            inputs = _model_inputs(test, ssl_mode)
            as_genre = []
            for k in (0, len(GENRES) - 1):
                gk = torch.Generator().manual_seed(seed)
                batch = {**inputs, "genre": torch.full_like(torch.as_tensor(inputs["genre"]), k)}
                as_genre.append(positions_from_vector(_batched(lambda b: generate(b, gk), batch, e.batch_size).double()))
            timings["sampling"] += time.perf_counter() - t0
            genre_effect = genre_swap(*as_genre)
    t0 = time.perf_counter()
    draws = reference_repeats(e) if e.reference_rows else 0
    if draws:
        # The Real and Mean pose rows score the same motion in every draw: what does not draw
        # with the seed is computed once (the same numbers as recomputing it each draw).
        mean_emb = suite.encode(mean_pose) if evaluator is not None else None
        real_fixed = suite.fixed(test["motion"], real_emb)
        mean_fixed = suite.fixed(mean_pose, mean_emb)
    for r in range(draws):
        # Their own draws from each repeat's seed: the reference rows are the same whatever
        # model is scored (its sampler consumes the sampling generator as it pleases), so two
        # models' tables on one set share their Real / Random / Mean rows. They cost no
        # sampling, so they get more repeats than the model (eval.reference_repeats).
        seed = int(e.seed) + r
        g = torch.Generator().manual_seed(seed)
        idx = torch.randint(0, n, (n,), generator=g)
        row = {**real_fixed, **suite.seeded(real_emb, seed)}
        if evaluator is not None:  # FID of a bootstrap resample against the test set

            fid = FrechetDistance(real_emb.shape[1])
            fid.update(real_emb, real=True)
            fid.update(real_emb[idx], real=False)
            row["FID"] = next(iter(_scalar_dict(fid.compute()).values()))
        rows["Real motion"].append(row)
        rows["Random training motion"].append(suite(random_windows(train_ds, n, g), seed))
        if val_ds is not None:  # drawn after the rows above, which keep their numbers
            rows[HELD_OUT_REAL].append(suite(random_windows(val_ds, n, g), seed))
        rows["Mean pose"].append({**mean_fixed, **suite.seeded(mean_emb, seed)})
    timings["metrics"] += time.perf_counter() - t0
    result_rows = []
    for name in ("Real motion", HELD_OUT_REAL, "Random training motion", "Mean pose", "model"):
        if not rows.get(name):
            continue
        metrics = summarize_repeats(rows[name])
        if name == "model":
            if pooled_emb and evaluator is not None:

                fid = FrechetDistance(real_emb.shape[1])
                fid.update(real_emb, real=True)
                fid.update(torch.cat(pooled_emb), real=False)
                metrics["FID_pooled"] = {"mean": next(iter(_scalar_dict(fid.compute()).values())), "ci": float("nan"), "n": 1}
                metrics["FID_per_repeat"] = {"mean": float("nan"), "ci": float("nan"),
                                             "values": [row["FID"] for row in rows["model"]]}
            for k, v in (swap or {}).items():
                metrics[k if k.startswith("swap_") else f"swap_{k}"] = {"mean": v, "ci": float("nan"), "n": 1}
            for k, v in (genre_effect or {}).items():
                metrics[k] = {"mean": v, "ci": float("nan"), "n": 1}
        row = {"method": name if name != "model" else "model", "metrics": metrics}
        if name == "model":  # which eval.ssl mode, and what it handed the model
            row.update({"ssl": ssl_mode, "hands": SSL_HANDS[ssl_mode]})
        result_rows.append(row)
    order = ["R@1", "R@2", "R@3", "FID", "FID_pooled", "Diversity", "APD", "MPJPE", "MPJPE_root", "PA_MPJPE",
             "M_MPJPE", "foot_skating", "PFC", "penetration_mm", "floating_mm"]
    extra = sorted({k for r in result_rows for k in r["metrics"]} - set(order) - {"FID_per_repeat"})
    result = {
        "protocol": f"{'release' if evaluator is not None and evaluator.protocol == 'release' else 'mospa'}"
                    f" (R-precision {e.rprecision}, pool {min(e.pool_size, n)}; diversity {min(e.diversity_pairs, n)} pairs;"
                    f" {ignore_list_note(dm, cfg.data)})",
        "scoring": DESCRIPTIONS[scoring],
        "checkpoint": _checkpoint_info(checkpoint),
        "floor": {"height": suite.floor, "source": suite.floor_source},
        "evaluator": "none (embedding metrics skipped)" if evaluator is None else
                     f"{getattr(evaluator, 'path', '?')} (trained on {evaluator.protocol} split"
                     f"{': TRAIN + VAL + TEST, the release defect' if evaluator.protocol == 'release' else ': train + val'})",
        "repeats": int(e.repeats),
        "reference_repeats": reference_repeats(e) if e.reference_rows else 0,
        "clips": n,
        "sampling": f"{sampler}, {steps} steps, guidance {guidance}",
        "ssl": SSL_DESCRIPTIONS[ssl_mode] if ssl_mode == "gt" else
               SSL_DESCRIPTIONS[ssl_mode].format(hop=hops.resolved(module.seq_len)[0], context=hops.resolved(module.seq_len)[1],
                                                 refresh="x0 refresh" if hops.refresh else "held pose",
                                                 moving=int(moving.sum()), n=n,
                                                 renderer=heard["renderer"] if heard else "",
                                                 source=heard["source"] if heard else ""),
        "ssl_mode": ssl_mode,
        **({"heard": {"approximate": heard["approximate"], "source": heard["source"], "renderer": heard["renderer"]}}
           if heard else {}),
        "seconds": {**{k: round(v, 2) for k, v in timings.items()}, "total": round(time.perf_counter() - t_start, 2)},
        "metric_order": [k for k in order + extra],
        "rows": result_rows,
    }
    _write_outputs(result, out)
    _log_wandb_table(result)
    return result


def _log_wandb_table(result: dict) -> None:
    try:
        import wandb  # lazy: wandb (a slow import) only when a run logs to it
    except ImportError:  # pragma: no cover
        return
    if wandb.run is None:
        return
    keys = result["metric_order"]
    table = wandb.Table(columns=["method", "protocol", "scoring", "checkpoint"] + [f"{k}" for k in keys]
                        + [f"{k}_ci" for k in keys])
    ckpt = _checkpoint_text(result.get("checkpoint"))
    for r in result["rows"]:
        vals = [r["metrics"].get(k, {}).get("mean") for k in keys]
        cis = [r["metrics"].get(k, {}).get("ci") for k in keys]
        table.add_data(r["method"], result["protocol"], result.get("scoring"), ckpt, *vals, *cis)
    wandb.log({"eval/table": table})


def eval_command(ckpt: str, evaluator_path: str | None, repeats: int | None, out: str, overrides: list[str]) -> int:
    """``mospa eval --ckpt C [--evaluator E] [--repeats R] --out DIR [key=value ...]``."""


    # The checkpoint's config, with this command's overrides (data.root, eval.*) on top; the body
    # model file only ever from this command's own config (never one a checkpoint names).
    cfg = compose(overrides)
    module = load_checkpoint(ckpt, smplx_model=cfg.body.smplx_model)
    merged = OmegaConf.merge(cfg, {k: v for k, v in OmegaConf.to_container(module.cfg).items()
                                   if k in ("data", "body", "model", "diffusion")})
    for tok in overrides:
        key = tok.split("=", 1)[0]
        if key.split(".")[0] in ("data", "diffusion", "body"):
            merged = OmegaConf.merge(merged, OmegaConf.from_dotlist([tok]))
    cfg = merged
    if repeats is not None:
        cfg.eval.repeats = int(repeats)
    dm = SAMDataModule(cfg.data, cfg.body)
    dm.prepare_data()
    dm.setup("test")
    evaluator = edm = None
    path = evaluator_path or cfg.evaluator.path
    if path:

        evaluator = load_evaluator(path)
        edm = evaluator_datamodule(cfg, dm, evaluator)
        check_compatible(evaluator, edm)
    else:
        print("mospa eval: no evaluator given (--evaluator or evaluator.path): FID, R-precision and Diversity "
              "are skipped. Train one with 'mospa train-evaluator'.")
    outp = Path(out)
    result = evaluate(module, dm, evaluator, cfg, outp, evaluator_dm=edm if evaluator is not None else None,
                      checkpoint={"path": str(Path(ckpt).resolve()), "reason": "given to mospa eval --ckpt"})
    save_config(cfg, outp)
    print(_table_markdown(result))
    print(f"wrote {outp / 'eval.json'}, eval.md, eval.csv")
    return 0


def evaluator_cache_key(cfg) -> str:
    """The cached evaluator's key beside the dataset fingerprint: its config, the feature parts
    and, when not the default, the feature recipe (the causal recipe is other features)."""



    spec = {"ev": OmegaConf.to_container(cfg.evaluator), "parts": list(cfg.data.feature_parts)}
    options = recipe_options(cfg.data)
    if options.get("causal"):  # only when set: the default recipe's evaluators keep their folders
        spec["recipe"] = options
    return hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:10]


def ensure_evaluator(cfg, dm):
    """``evaluator.path`` if set; otherwise an evaluator for this data and evaluator config,
    trained once and cached under ``<feature cache>/evaluators/`` (a lock file keeps parallel
    sweep workers from training it twice)."""


    if cfg.evaluator.path:
        ev = load_evaluator(cfg.evaluator.path)
        edm = evaluator_datamodule(cfg, dm, ev)
        check_compatible(ev, edm)
        return ev, edm

    key = evaluator_cache_key(cfg)
    folder = cache_dir(cfg.data) / "evaluators" / f"{dm.fingerprint}-{key}"
    path = folder / "evaluator.ckpt"
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not path.is_file():
            ev_cfg = cfg.copy()
            ev_cfg.run.dir = str(folder)
            ev_cfg.train.resume = "last"
            ev_cfg.logger.wandb.enabled = False

            saved = os.environ.pop("MOSPA_RUN_DIR", None)
            try:
                # the evaluator needs motion in metres: it builds its own data module then
                path = Path(train_evaluator(ev_cfg, datamodule=dm if dm.stats is None else None))
            finally:
                if saved is not None:
                    os.environ["MOSPA_RUN_DIR"] = saved
    ev = load_evaluator(path)
    check_compatible(ev, dm)
    return ev, dm


SCORE_CHECKPOINTS = ("best", "last")


def scored_checkpoint(run_dir: Path, rule: str, monitor: str) -> tuple[Path, str]:
    """The checkpoint ``mospa run`` scores under ``run.score_checkpoint`` (best | last), and why."""
    folder = Path(run_dir) / "checkpoints"
    last = folder / "last.ckpt"
    if rule == "last":
        return last, "run.score_checkpoint=last: the last epoch's weights, as the release scores a fixed late checkpoint"
    best = sorted(folder.glob("best-*.ckpt"))
    if best:
        return best[-1], f"run.score_checkpoint=best: the best {monitor} on the validation split (train.monitor)"
    return last, f"run.score_checkpoint=best, but no best-*.ckpt was written (was {monitor} logged?): the last one"


def run_command(overrides: list[str]) -> int:
    """``mospa run``: train, then evaluate the checkpoint ``run.score_checkpoint`` names into run.dir."""

    cfg = compose(overrides)
    if cfg.run.score_checkpoint not in SCORE_CHECKPOINTS:
        raise EvaluationError(f"run.score_checkpoint={cfg.run.score_checkpoint!r}: expected one of {SCORE_CHECKPOINTS}")
    dm = SAMDataModule(cfg.data, cfg.body)
    run_dir = train(cfg, datamodule=dm)
    dm.prepare_data()
    ckpt, why = scored_checkpoint(run_dir, cfg.run.score_checkpoint, cfg.train.monitor)
    info_path = run_dir / "run.json"
    info = json.loads(info_path.read_text()) if info_path.is_file() else {}
    info["scored_checkpoint"] = {"path": str(ckpt.relative_to(run_dir)), "why": why}
    info_path.write_text(json.dumps(info, indent=2))
    module = load_checkpoint(ckpt, smplx_model=cfg.body.smplx_model)
    dm.setup("test")
    evaluator, edm = ensure_evaluator(cfg, dm)
    wb = _reopen_wandb(cfg, run_dir)
    try:
        result = evaluate(module, dm, evaluator, cfg, run_dir, evaluator_dm=edm,
                          checkpoint={"path": str(Path(ckpt).resolve()), "reason": why})
        if wb is not None:
            for r in result["rows"]:
                if r["method"] == "model":
                    wb.summary.update({f"eval/{k}": v["mean"] for k, v in r["metrics"].items()
                                       if isinstance(v.get("mean"), float)})
    finally:
        if wb is not None:
            wb.finish()
    print(_table_markdown(result))
    print(f"run folder: {run_dir} (eval.json, eval.md, eval.csv; evaluated {ckpt.name}: {why})")
    return 0


def _reopen_wandb(cfg, run_dir: Path):
    """The training run's wandb run, resumed, so the eval table lands beside its curves."""
    w = cfg.logger.wandb
    id_file = run_dir / "wandb_id.txt"
    if not w.enabled or w.mode == "disabled" or not id_file.is_file():
        return None
    import wandb  # lazy: wandb (a slow import) only when a run logs to it

    return wandb.init(id=id_file.read_text().strip(), resume="allow", dir=str(run_dir), mode=w.mode,
                      project=w.project, entity=w.entity, group=w.group)
