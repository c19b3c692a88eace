"""``mospa sweep report DIR``: one table of a sweep's results, like the paper's.

Reads ``DIR/sweep.json`` (written by ``mospa sweep run``) for the runs expected and their
settings, and each run's ``eval.json`` (written by ``mospa run``)::

    {"protocol": "mospa", "rows": [{"method": "model", "metrics": {"FID": {"mean": 7.9, "ci": 0.1}, ...}},
                                   {"method": "real", "metrics": {...}}]}

and writes, in DIR:

- ``report.md``: one row per run, its setting (the parameters that differ across runs; for the
  ablation sweep, the row name, with the paper's FID beside it), each metric as ``mean ± ci``
  and the best value of each metric in bold; a real-motion reference row when the eval files
  have one; then the runs that are missing or failed.
- ``report.csv``: the same numbers, one column per metric and one for its CI, plus ``best_in``.
- ``plots/<metric>.png``: the metric against each swept setting, error bars from the CIs.

Selection never looks at the test split. The sweep's ``metric`` is a validation one
(``val/...``, each run's last logged value in its ``metrics.csv``); its column is shown when
runs logged it, and the report's "Selection and the test split" section says which run it
chooses and how the test split was used: in a grid every named row is scored on the test split
once and nothing is chosen; in a search (random, bayes) runs train only, and the chosen run is
scored on the test split once, into ``<run>/test/`` (the report prints the command and, once it
is there, the result).

Replicates. When the sweep has a replicate axis (``run.seed``, ``--replicates N``; sweep.json's
``replicates``), the runs of a row (its parameters without the axis) are one group: each metric
is the mean over the row's seeds ± the 95% t-interval over seeds (n - 1 degrees of freedom; n
shown), every seed's value is in report.csv beside the within-run evaluation interval (over the
eval repeats: ``<metric>_eval_ci``, never the seed interval), and each row is compared with a
reference row (default ``full``; ``reference=``): the difference of the means with its 95% Welch
interval, and a mark where Welch's two-sided t-test rejects equal means at 0.05 after Holm's
correction over the rows of that metric. A row with fewer than 2 seeds (or a reference with
fewer) gets no interval and no mark, and the report says so. Plots take their error bars from the
seed intervals and show every seed.

Which value is best: lower for FID, MPJPE, foot skating, PFC, penetration, floating and
facing error; higher for R@k, approach accuracy (agreement), the swap test's opposite-turn
fraction and the genre swap (how much faster the same clip moves as sensitive than as dull);
for Diversity and APD the one closest to the real-motion row when there is one (higher
otherwise). Metrics of unknown direction get no best in bold; a difference in them is still
tested and marked with *.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml
from scipy import stats

from mospa.sweeps.runner import validation_value
from mospa.sweeps.spec import (
    SEARCH_METHODS,
    VALIDATION_PREFIX,
    format_value,
    replicate_name,
    row_label,
)

# The reference row differences are taken against, unless the command names another.
DEFAULT_REFERENCE = "full"
# Confidence of the seed and difference intervals, and the level of the (Holm-corrected) test.
CONFIDENCE = 0.95
ALPHA = 0.05
MARK = "*"
TEST_NAME = "Welch's two-sided t-test (unequal variances)"

REAL_METHODS = ("real", "real motion", "real_motion", "gt", "ground truth", "ground_truth")
MODEL_METHOD = "model"

# The paper's Tables 3 and 4 (FID on the SAM test set), for the ablation sweep's rows.
PAPER_ABLATION_FID = {
    "full": 7.981, "latent256": 9.226, "heads4": 9.282, "steps100": 8.456, "steps4": 8.387,
    "no_genre": 10.930, "no_mfcc": 9.070, "no_tempogram": 10.786,
}

# The paper's Table 2 (SAM test set), for the baselines sweep's rows (setting ``model``).
PAPER_TABLE2_FID = {
    "edge": 13.993, "popdg": 20.967, "lodge": 102.289, "bailando": 168.396, "mospa": 7.981,
}
# Which setting a sweep's rows are named by, and the paper's FID of each row.
PAPER_FID_BY_SETTING = {"ablation": PAPER_ABLATION_FID, "model": PAPER_TABLE2_FID}

_REAL_LIKE = ("diversity", "apd", "multimodality")
_HIGHER = ("r@", "r_precision", "r-precision", "top", "agree", "accuracy", "opposite", "toward", "mirror",
           "ordered", "genre_swap")
_LOWER = ("fid", "mpjpe", "skat", "pfc", "penetr", "float", "facing", "error", "dist", "diff")


def metric_goal(name: str) -> str | None:
    """``min``, ``max`` or ``real`` (closest to real motion), or None when unknown.

    By name, so the report needs no torch; tests check it agrees with
    ``mospa.evaluation.protocol.LOWER_IS_BETTER``."""
    n = name.lower()
    if any(k in n for k in _REAL_LIKE):
        return "real"
    if any(k in n for k in _HIGHER):
        return "max"
    if any(k in n for k in _LOWER):
        return "min"
    return None


@dataclass
class Entry:
    id: str
    params: dict[str, Any] = field(default_factory=dict)
    state: str = "missing"
    error: str | None = None
    metrics: dict[str, tuple[float, float | None]] = field(default_factory=dict)  # model row
    real: dict[str, tuple[float, float | None]] = field(default_factory=dict)
    protocol: str | None = None
    order: list[str] = field(default_factory=list)  # eval.json's metric_order, if any
    in_manifest: bool = True
    val: float | None = None  # the sweep's validation metric (last logged value)
    row: str = ""  # the row it belongs to (its parameters without the replicate axis)
    replicate: Any = None  # its replicate axis value (the seed)
    name: str = ""  # <row>/seed<k>

    @property
    def ok(self) -> bool:
        return bool(self.metrics) or self.val is not None


@dataclass
class SeedStat:
    """One metric of one row over its seeds."""

    values: list[float]  # one per seed, in seed order
    seeds: list[Any]
    eval_cis: list[float | None]  # each run's own evaluation interval (over eval repeats)
    mean: float
    sd: float | None  # sample standard deviation (n - 1); None for n < 2
    half: float | None  # half-width of the 95% t-interval over seeds; None for n < 2

    @property
    def n(self) -> int:
        return len(self.values)


@dataclass
class Diff:
    """One row against the reference row, for one metric."""

    diff: float  # mean(row) - mean(reference)
    half: float  # half-width of the 95% Welch interval of the difference
    df: float  # Welch-Satterthwaite degrees of freedom
    p: float  # two-sided p-value of Welch's t-test
    p_holm: float = float("nan")  # after Holm's correction over the rows of this metric
    significant: bool = False


@dataclass
class Group:
    """The runs of one row (a setting), over the replicate axis."""

    row: str
    params: dict[str, Any]  # the row's parameters (without the axis)
    entries: list[Entry]
    stats: dict[str, SeedStat] = field(default_factory=dict)
    diffs: dict[str, Diff] = field(default_factory=dict)
    val: SeedStat | None = None  # the sweep's validation metric over seeds

    @property
    def n(self) -> int:
        """Seeds with results."""
        return sum(e.ok for e in self.entries)


@dataclass
class Report:
    dir: Path
    name: str
    entries: list[Entry]
    settings: list[str]  # parameter names shown as the row's setting
    metrics: list[str]
    best: dict[str, set[str]]  # metric -> ids of the best runs
    real: dict[str, tuple[float, float | None]]
    markdown: str = ""
    plots: list[Path] = field(default_factory=list)
    method: str | None = None
    selection_metric: str | None = None  # the sweep's val/ metric
    selection_goal: str = "minimize"
    chosen: str | None = None  # id of the run the validation metric chooses
    axis: str | None = None  # the replicate axis (None: one run per row, nothing grouped)
    groups: list[Group] = field(default_factory=list)
    reference: str | None = None  # the row differences are taken against (when it is there)
    reference_wanted: str = DEFAULT_REFERENCE
    chosen_row: str | None = None  # the row the validation metric's mean over seeds chooses
    group_best: dict[str, set[str]] = field(default_factory=dict)  # metric -> best rows (by mean)

    @property
    def grouped(self) -> bool:
        return self.axis is not None

    @property
    def caption(self) -> str | None:
        """What a cell is, for a page that shows the markdown tables (mospa report)."""
        if not self.grouped:
            return None
        return (f"Rows grouped over {self.axis}: each cell is the mean over the row's seeds ± the 95% "
                f"t-interval over seeds (n shown); {MARK} marks a difference from the reference row "
                f"({self.reference or 'none'}) significant at {ALPHA:g} by {TEST_NAME}, Holm-corrected over "
                f"the rows of each metric.")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or x is None:
        return None
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _metrics_of(row: dict) -> dict[str, tuple[float, float | None]]:
    out = {}
    for name, m in (row.get("metrics") or {}).items():
        if isinstance(m, dict):
            mean, ci = _num(m.get("mean")), _num(m.get("ci"))
        else:
            mean, ci = _num(m), None
        if mean is not None:
            out[str(name)] = (mean, ci)
    return out


def _load_eval(entry: Entry, path: Path) -> None:
    data = _read_json(path)
    if not isinstance(data, dict) or not isinstance(data.get("rows"), list):
        entry.error = f"{path.name} is not readable"
        return
    entry.protocol = data.get("protocol")
    if isinstance(data.get("metric_order"), list):
        entry.order = [str(m) for m in data["metric_order"]]
    rows = [r for r in data["rows"] if isinstance(r, dict)]
    model = next((r for r in rows if str(r.get("method", "")).lower() == MODEL_METHOD), None)
    if model is None:
        model = next((r for r in rows if str(r.get("method", "")).lower() not in REAL_METHODS), None)
    real = next((r for r in rows if str(r.get("method", "")).lower() in REAL_METHODS), None)
    if model is not None:
        entry.metrics = _metrics_of(model)
    if real is not None:
        entry.real = _metrics_of(real)


def gather(sweep_dir: str | Path, reference: str | None = None) -> Report:
    """Every run of the sweep folder, in the sweep's order, with its model row's metrics; with a
    replicate axis, the rows grouped over it and compared with ``reference`` (default ``full``)."""
    d = Path(sweep_dir)
    manifest = _read_json(d / "sweep.json")
    metric = manifest.get("metric") if isinstance(manifest, dict) else None
    sel_name = str(metric.get("name")) if isinstance(metric, dict) and metric.get("name") else None
    sel_name = sel_name if sel_name and sel_name.startswith(VALIDATION_PREFIX) else None
    entries: dict[str, Entry] = {}
    if isinstance(manifest, dict):
        for r in manifest.get("runs", []):
            entries[r["id"]] = Entry(id=r["id"], params=dict(r.get("params") or {}), row=str(r.get("row") or ""),
                                     replicate=r.get("replicate"), name=str(r.get("name") or ""))
    # Run folders: every sub-folder holding a status.json or an eval.json.
    found = sorted({p.parent for p in d.glob("*/status.json")} | {p.parent for p in d.glob("*/eval.json")})
    for run_dir in found:
        rid = run_dir.relative_to(d).as_posix()
        e = entries.get(rid)
        if e is None:
            e = entries[rid] = Entry(id=rid, in_manifest=not isinstance(manifest, dict))
        st = _read_json(run_dir / "status.json")
        if isinstance(st, dict):
            e.state = str(st.get("state", "unknown"))
            e.error = st.get("error")
            if not e.params and isinstance(st.get("params"), dict):
                e.params = dict(st["params"])
            if not e.row and st.get("row"):
                e.row, e.name, e.replicate = str(st["row"]), str(st.get("name") or ""), st.get("replicate")
        elif (run_dir / "eval.json").is_file():
            e.state = "done"
        if (run_dir / "eval.json").is_file():
            _load_eval(e, run_dir / "eval.json")
        if sel_name:
            v = validation_value(run_dir, sel_name)
            e.val = None if v is None else v[0]
    all_entries = list(entries.values())
    ok = [e for e in all_entries if e.ok]

    # The row's setting: parameters whose values differ across the runs.
    keys: list[str] = []
    for e in all_entries:
        for k in e.params:
            if k not in keys:
                keys.append(k)
    settings = [k for k in keys if len({format_value(e.params.get(k)) for e in all_entries if e.params}) > 1]
    if not settings and isinstance(manifest, dict):
        settings = [k for k in manifest.get("varying", []) if k in keys]
    axis = _axis_of(manifest, settings)
    if axis:
        settings = [k for k in settings if k != axis]

    metrics: list[str] = []
    for e in ok:  # eval.json's own order first, then any others as they come
        for m in list(e.order) + list(e.metrics):
            if m not in metrics and any(m in x.metrics for x in ok):
                metrics.append(m)
    real: dict[str, tuple[float, float | None]] = {}
    for e in ok:
        for m, v in e.real.items():
            real.setdefault(m, v)

    best = _best_of([(e.id, e.metrics, e.real) for e in ok], metrics, real)
    name = manifest.get("name") if isinstance(manifest, dict) else d.name
    goal = str(metric.get("goal", "minimize")) if isinstance(metric, dict) else "minimize"
    scored = [e for e in all_entries if e.val is not None]
    chosen = None
    if scored:
        chosen = (max if goal == "maximize" else min)(scored, key=lambda e: e.val).id
    report = Report(dir=d, name=str(name or d.name), entries=all_entries, settings=settings, metrics=metrics,
                    best=best, real=real, method=manifest.get("method") if isinstance(manifest, dict) else None,
                    selection_metric=sel_name, selection_goal=goal, chosen=chosen, axis=axis,
                    reference_wanted=reference or DEFAULT_REFERENCE)
    if axis:
        _group(report)
    return report


def _axis_of(manifest: Any, settings: Sequence[str]) -> str | None:
    """The replicate axis sweep.json names; for a sweep.json of an older mospa, ``run.seed`` when it
    varies across the runs."""
    if isinstance(manifest, dict) and "replicates" in manifest:
        axis = manifest.get("replicates")
        return str(axis) if axis else None
    return "run.seed" if "run.seed" in settings else None


def _best_of(items: Sequence[tuple[str, dict, dict]], metrics: Sequence[str],
             real: dict[str, tuple[float, float | None]]) -> dict[str, set[str]]:
    """metric -> keys of the best items, each item (key, its metrics, its real-motion metrics)."""
    best: dict[str, set[str]] = {}
    for m in metrics:
        goal = metric_goal(m)
        vals = [(k, ms[m][0], (rl.get(m) or real.get(m) or (None,))[0]) for k, ms, rl in items if m in ms]
        if not vals or goal is None:
            continue
        if goal == "real" and all(r is not None for _, _, r in vals):
            score = {i: abs(v - r) for i, v, r in vals}
        elif goal in ("max", "real"):
            score = {i: -v for i, v, _ in vals}
        else:
            score = {i: v for i, v, _ in vals}
        target = min(score.values())
        best[m] = {i for i, sc in score.items() if math.isclose(sc, target, rel_tol=1e-12, abs_tol=1e-12)}
    return best


# ------------------------------------------------------------------ seeds: intervals and tests
def seed_interval(values: Sequence[float], confidence: float = CONFIDENCE) -> tuple[float, float | None, float | None]:
    """(mean, half-width of the t-interval, sample sd) of one row's per-seed values; the half-width
    is t_{(1+confidence)/2, n-1} * sd / sqrt(n), and None (with the sd) for fewer than 2 values."""
    x = np.asarray(values, dtype=float)
    mean = float(x.mean())
    if x.size < 2:
        return mean, None, None
    sd = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * sd / math.sqrt(x.size))
    return mean, half, sd


def welch(a: Sequence[float], b: Sequence[float], confidence: float = CONFIDENCE) -> Diff:
    """mean(a) - mean(b) with its Welch interval, and Welch's two-sided t-test of equal means (the
    p-value of ``scipy.stats.ttest_ind(a, b, equal_var=False)``). Both need 2 values or more. With
    no spread in either (every seed the same), a difference of 0 has p = 1; any other difference
    has p = NaN: the test is undefined (it would give p = 0 to 0, 0, 0 against 1, 1, 1, which a
    permutation test of 3 against 3 puts at 0.1), and the row is neither tested nor marked."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.size < 2 or y.size < 2:
        raise ValueError("welch: each side needs at least 2 values")
    diff = float(x.mean() - y.mean())
    va, vb = float(x.var(ddof=1)) / x.size, float(y.var(ddof=1)) / y.size
    se = math.sqrt(va + vb)
    if se == 0.0:
        return Diff(diff=diff, half=0.0, df=float(x.size + y.size - 2), p=1.0 if diff == 0.0 else math.nan)
    df = (va + vb) ** 2 / (va ** 2 / (x.size - 1) + vb ** 2 / (y.size - 1))
    t = diff / se
    p = float(2.0 * stats.t.sf(abs(t), df))
    half = float(stats.t.ppf(0.5 + confidence / 2, df) * se)
    return Diff(diff=diff, half=half, df=float(df), p=p)


def holm(pvalues: dict[str, float]) -> dict[str, float]:
    """Holm's step-down adjusted p-values (key -> adjusted p): with the m p-values sorted,
    p_(i) becomes max over j <= i of min(1, (m - j + 1) p_(j)). A hypothesis is rejected at
    level alpha when its adjusted p-value is <= alpha."""
    order = sorted(pvalues, key=lambda k: pvalues[k])
    m = len(order)
    out: dict[str, float] = {}
    running = 0.0
    for i, k in enumerate(order):
        running = max(running, min(1.0, (m - i) * pvalues[k]))
        out[k] = running
    return out


def _stat(entries: Sequence[Entry], value) -> SeedStat | None:
    pts = [(e.replicate, v, ci) for e in entries if (vc := value(e)) is not None for v, ci in [vc]]
    if not pts:
        return None
    pts.sort(key=lambda p: (not isinstance(p[0], (int, float)), p[0] if isinstance(p[0], (int, float)) else str(p[0])))
    mean, half, sd = seed_interval([v for _, v, _ in pts])
    return SeedStat(values=[v for _, v, _ in pts], seeds=[s for s, _, _ in pts], eval_cis=[c for _, _, c in pts],
                    mean=mean, sd=sd, half=half)


def _group(report: Report) -> None:
    """Group the entries by row; seed intervals, differences from the reference row, Holm."""
    axis = report.axis
    groups: dict[str, Group] = {}
    for e in report.entries:
        if not e.row:
            e.row = row_label(e.params, [k for k in report.settings if k in e.params])
        if e.replicate is None and axis in e.params:
            e.replicate = e.params[axis]
        if not e.name:
            e.name = replicate_name(e.row, e.replicate) if e.replicate is not None else e.row
        g = groups.get(e.row)
        if g is None:
            g = groups[e.row] = Group(row=e.row, params={k: v for k, v in e.params.items() if k != axis}, entries=[])
        g.entries.append(e)
    for g in groups.values():
        ok = [e for e in g.entries if e.ok]
        for m in report.metrics:
            st = _stat(ok, lambda e, m=m: e.metrics.get(m))
            if st is not None:
                g.stats[m] = st
        g.val = _stat(ok, lambda e: None if e.val is None else (e.val, None))
    report.groups = list(groups.values())
    ref = groups.get(report.reference_wanted)
    report.reference = ref.row if ref is not None else None
    if ref is not None:
        for m in report.metrics:
            rs = ref.stats.get(m)
            if rs is None or rs.n < 2:
                continue
            tested = {}
            for g in report.groups:
                st = g.stats.get(m)
                if g is ref or st is None or st.n < 2:
                    continue
                g.diffs[m] = welch(st.values, rs.values)
                if not math.isnan(g.diffs[m].p):  # an undefined test is no member of Holm's family
                    tested[g.row] = g.diffs[m].p
            for row, p_adj in holm(tested).items():
                dm = groups[row].diffs[m]
                dm.p_holm = p_adj
                dm.significant = p_adj <= ALPHA
    report.group_best = _best_of([(g.row, {m: (s.mean, s.half) for m, s in g.stats.items()}, {})
                                  for g in report.groups if g.stats], report.metrics, report.real)
    with_val = [g for g in report.groups if g.val is not None]
    if with_val:
        pick = max if report.selection_goal == "maximize" else min
        report.chosen_row = pick(with_val, key=lambda g: g.val.mean).row


# ------------------------------------------------------------------ writing
def _fmt(x: float, like: float | None = None) -> str:
    """3 decimals (as the paper's tables), 1 from 1000 up; ``like`` picks the decimals (a CI is
    written with its mean's)."""
    digits = 1 if abs(x if like is None else like) >= 1000 else 3
    out = f"{x:.{digits}f}"
    return out[1:] if out.startswith("-") and float(out) == 0 else out


def _cell(v: tuple[float, float | None] | None) -> str:
    if v is None:
        return "–"
    mean, ci = v
    return _fmt(mean) + (f" ± {_fmt(ci, like=mean)}" if ci is not None else "")


# A run's eval.ssl setting, labelled with what that mode hands the model (and which input
# carries the ground truth's answer): mospa.evaluation.protocol.SSL_HANDS, short, without torch.
SSL_LABELS = {
    "gt": "gt (GT ears + GT SSL: both carry the answer)",
    "world": "world (GT ears + closed-loop SSL: the ears carry the answer)",
    "heard": "heard (mono heard through the generated head + closed-loop SSL: nothing of the answer)",
}


def _setting_cell(key: str, value: Any) -> str:
    text = format_value(value)
    if key == "eval.ssl" and str(value) in SSL_LABELS:
        return SSL_LABELS[str(value)]
    return text


def _setting_cells(report: Report, e: Entry, labelled: bool = True) -> list[str]:
    """The row's setting cells; ``labelled``: an eval.ssl value with its :data:`SSL_LABELS` words
    (the markdown table), else the bare value (the CSV)."""
    cell = _setting_cell if labelled else (lambda k, v: format_value(v))
    return [cell(k, e.params[k]) if k in e.params else "" for k in report.settings]


def _paper_column(report: Report) -> str | None:
    """The setting whose rows have a paper FID (ablation rows, or Table 2's methods)."""
    for key in PAPER_FID_BY_SETTING:
        if key in report.settings:
            return key
    return None


def _val_column(report: Report) -> str | None:
    """The selection metric's column, when any run logged it."""
    return report.selection_metric if any(e.val is not None for e in report.entries) else None


def to_markdown(report: Report) -> str:
    if report.grouped:
        return _grouped_markdown(report)
    paper = _paper_column(report)
    val = _val_column(report)
    head = ["run"] + report.settings + (["paper FID"] if paper else []) + ([val] if val else []) + report.metrics
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]

    def esc(s: str) -> str:
        return s.replace("|", "\\|")

    if report.real:
        cells = ["real motion"] + [""] * len(report.settings) + ([""] if paper else []) + ([""] if val else [])
        cells += [_cell(report.real.get(m)) for m in report.metrics]
        lines.append("| " + " | ".join(esc(c) for c in cells) + " |")
    for e in report.entries:
        if not e.ok:
            continue
        cells = [e.id + ("" if e.in_manifest else " †")] + _setting_cells(report, e)
        if paper:
            row, table = e.params.get(paper), PAPER_FID_BY_SETTING[paper]
            cells.append(_fmt(table[row]) if row in table else "")
        if val:
            c = "–" if e.val is None else _fmt(e.val)
            cells.append(f"**{c}**" if e.id == report.chosen else c)
        for m in report.metrics:
            c = _cell(e.metrics.get(m))
            cells.append(f"**{c}**" if e.id in report.best.get(m, ()) else c)
        lines.append("| " + " | ".join(esc(c) for c in cells) + " |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ grouped over seeds
def _shown_settings(report: Report) -> list[str]:
    """The setting columns of the grouped table: none when the row label is the one setting's value."""
    if len(report.settings) == 1:
        k = report.settings[0]
        if all(g.row == row_label(g.params, [k]) for g in report.groups if k in g.params):
            return []
    return list(report.settings)


def _seed_cell(st: SeedStat | None) -> str:
    if st is None:
        return "–"
    return _fmt(st.mean) + (f" ± {_fmt(st.half, like=st.mean)}" if st.half is not None else "")


def _p_text(p: float) -> str:
    if math.isnan(p):
        return "no spread over seeds: not tested"
    return "p < 0.001" if p < 0.001 else f"p {p:.3f}"


def _shown_groups(report: Report) -> list[Group]:
    return [g for g in report.groups if g.n]


def _grouped_markdown(report: Report) -> str:
    paper = _paper_column(report)
    shown = _shown_settings(report)
    val = _val_column(report)
    head = ["row"] + shown + (["paper FID"] if paper else []) + ["n"] + ([val] if val else []) + report.metrics
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]

    def esc(text: str) -> str:
        return text.replace("|", "\\|")

    if report.real:
        cells = ["real motion"] + [""] * len(shown) + ([""] if paper else []) + [""] + ([""] if val else [])
        cells += [_cell(report.real.get(m)) for m in report.metrics]
        lines.append("| " + " | ".join(esc(c) for c in cells) + " |")
    for g in _shown_groups(report):
        cells = [g.row] + [_setting_cell(k, g.params[k]) if k in g.params else "" for k in shown]
        if paper:
            row, table = g.params.get(paper), PAPER_FID_BY_SETTING[paper]
            cells.append(_fmt(table[row]) if row in table else "")
        cells.append(str(g.n))
        if val:
            c = _seed_cell(g.val)
            cells.append(f"**{c}**" if g.row == report.chosen_row else c)
        for m in report.metrics:
            c = _seed_cell(g.stats.get(m))
            if g.row in report.group_best.get(m, ()):
                c = f"**{c}**"
            if m in g.diffs and g.diffs[m].significant:
                c += f" {MARK}"
            cells.append(c)
        lines.append("| " + " | ".join(esc(c) for c in cells) + " |")
    return "\n".join(lines) + "\n" + _differences(report)


def _differences(report: Report) -> str:
    """The section comparing every row with the reference row."""
    ref = report.reference
    rows = ", ".join(f"`{g.row}`" for g in _shown_groups(report))
    out = [f"\n## Differences from `{ref or report.reference_wanted}`\n"]
    if ref is None:
        out.append(f"No row `{report.reference_wanted}` to compare with: nothing is tested (choose the reference "
                   f"with `mospa sweep report DIR --reference ROW`; rows: {rows or 'none'}).")
        return "\n".join(out) + "\n" + _few_seeds_note(report)
    refg = next(g for g in report.groups if g.row == ref)
    out.append(
        f"Each cell: mean(row) − mean(`{ref}`) ± the half-width of its 95% Welch interval, and the p-value of "
        f"{TEST_NAME} after Holm's correction over the rows compared on that metric; {MARK}: significant at "
        f"{ALPHA:g} after the correction (the same {MARK} as in the table above). The seeds are the replicates; "
        f"the within-run evaluation intervals play no part in the test.\n")
    if not any(refg.stats.get(m) is not None and refg.stats[m].n >= 2 for m in report.metrics):
        out.append(f"The reference row `{ref}` has fewer than 2 seeds: no difference is tested.")
        return "\n".join(out) + "\n" + _few_seeds_note(report)
    head = ["row", "n"] + report.metrics
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for g in _shown_groups(report):
        cells = [g.row, str(g.n)]
        for m in report.metrics:
            st, dm = g.stats.get(m), g.diffs.get(m)
            if g.row == ref:
                cells.append("reference")
            elif dm is not None:
                c = f"{dm.diff:+.3f} ± {_fmt(dm.half, like=dm.diff)} ({_p_text(dm.p_holm)})"
                cells.append(c + (f" {MARK}" if dm.significant else ""))
            elif st is not None and st.n < 2:
                cells.append("n < 2: not tested")
            else:
                cells.append("–")
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    out.append("\n".join(lines))
    return "\n".join(out) + "\n" + _few_seeds_note(report)


def _few_seeds_note(report: Report) -> str:
    few = [g for g in _shown_groups(report) if g.n < 2]
    if not few:
        return ""
    names = ", ".join(f"`{g.row}` (n = {g.n})" for g in few)
    return (f"\nRows with fewer than 2 seeds, shown without an interval or marks (one training seed says "
            f"nothing about the spread from seeds): {names}.\n")


def _grouped_header(report: Report) -> str:
    n_rows = len(_shown_groups(report))
    return (f"{n_rows} row(s) over the replicate axis `{report.axis}`. Each cell is the mean over the row's seeds "
            f"± the 95% t-interval over seeds (Student's t with n − 1 degrees of freedom; n is its column): the "
            f"spread that training seeds give. It is not the within-run evaluation interval (over one run's eval "
            f"repeats, a different and usually much narrower one), which report.csv keeps as `<metric>_eval_ci` "
            f"beside every seed's value. The best mean of each metric is in bold ({_goal_note(report)}); "
            f"{MARK}: different from the reference row `{report.reference or report.reference_wanted}` "
            f"({TEST_NAME} at {ALPHA:g}, Holm-corrected; see Differences).\n\n")



def _selection_note(report: Report) -> str:
    """Which run the validation metric chooses, and how the test split was (or is to be) used."""
    sel = report.selection_metric
    search = report.method in SEARCH_METHODS
    lines = ["\n## Selection and the test split\n"]
    if not sel:
        lines.append("The sweep names no validation metric (`metric: val/...`): nothing is selected.")
    elif report.chosen is None:
        lines.append(f"No run has logged `{sel}` in its metrics.csv yet: nothing is selected.")
    elif report.grouped and report.chosen_row is not None:
        g = next(x for x in report.groups if x.row == report.chosen_row)
        lines.append(f"Ranked on `{sel}` ({report.selection_goal}; the validation split, each run's last logged "
                     f"value, averaged over the row's {g.val.n} seed(s)): row `{g.row}` is chosen.")
    else:
        e = next(x for x in report.entries if x.id == report.chosen)
        setting = " ".join(f"{k}={format_value(e.params[k])}" for k in report.settings if k in e.params)
        lines.append(f"Ranked on `{sel}` ({report.selection_goal}; the validation split, each run's last logged "
                     f"value): `{e.id}`{' (' + setting + ')' if setting else ''} is chosen.")
    tested = [e for e in report.entries if e.metrics]
    if not search:
        lines.append("\nA grid of named rows, each a configuration reported as it is: every row scored the test "
                     "split once, and no choice among them was made on it (bold marks the best value for reading).")
        return "\n".join(lines) + "\n"
    lines.append("\nA search: runs are chosen on the validation split only; the test split is scored once, for the "
                 "chosen configuration.")
    if tested:
        lines.append(f"Note: {len(tested)} run(s) of this search wrote test results (eval.json); they were not used "
                     "to choose.")
    if report.grouped and report.chosen_row is not None:
        g = next(x for x in report.groups if x.row == report.chosen_row)
        lines.append(f"\nScore each seed of `{g.row}` on the test split once (its runs' results, grouped, are the "
                     f"chosen configuration's):\n")
        for e in g.entries:
            cells = _test_cells(report, e.id)
            lines.append(f"- `{e.name}` ({e.id}/test/eval.json), scored once: {cells}" if cells is not None
                         else f"- `{e.name}`: `{_test_command(report, report.dir / e.id)}`")
        return "\n".join(lines) + "\n"
    if report.chosen is not None:
        run_dir = report.dir / report.chosen
        cells = _test_cells(report, report.chosen)
        if cells is not None:
            lines.append(f"\nTest split, scored once for `{report.chosen}` ({report.chosen}/test/eval.json): {cells}.")
        else:
            lines.append(f"\nNot scored on the test split yet. Score the chosen run once:\n\n"
                         f"    {_test_command(report, run_dir)}")
    return "\n".join(lines) + "\n"


def _test_cells(report: Report, run_id: str) -> str | None:
    """A run's test-split scores (its ``test/eval.json``) as one line of cells, None if unscored."""
    path = report.dir / run_id / "test" / "eval.json"
    test = _read_json(path)
    if not (isinstance(test, dict) and isinstance(test.get("rows"), list)):
        return None
    t = Entry(id=run_id)
    _load_eval(t, path)
    return ", ".join(f"{m} {_cell(v)}" for m, v in t.metrics.items())


def _test_command(report: Report, run_dir: Path) -> str:
    """``mospa eval`` of the chosen run's scored checkpoint (its run.score_checkpoint) into <run>/test."""
    try:
        cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) or {}
    except (OSError, yaml.YAMLError):
        cfg = {}
    rule = (cfg.get("run") or {}).get("score_checkpoint", "best")
    best = sorted((run_dir / "checkpoints").glob("best-*.ckpt"))
    ckpt = best[-1] if rule == "best" and best else run_dir / "checkpoints" / "last.ckpt"
    params = next((e.params for e in report.entries if e.id == run_dir.name), {})
    ev = params.get("evaluator.path") or (cfg.get("evaluator") or {}).get("path")
    return f"mospa eval --ckpt {ckpt}" + (f" --evaluator {ev}" if ev else "") + f" --out {run_dir / 'test'}"


def _missing(report: Report) -> list[Entry]:
    return [e for e in report.entries if not e.ok]


def _goal_note(report: Report) -> str:
    words = {"min": "lower is better", "max": "higher is better",
             "real": "closest to real motion is best" if report.real else "higher is better"}
    parts = [f"{m}: {words[g]}" for m in report.metrics if (g := metric_goal(m))]
    unknown = [m for m in report.metrics if metric_goal(m) is None]
    note = "; ".join(parts)
    if unknown:
        note += ("; " if note else "") + f"not marked (direction unknown): {', '.join(unknown)}"
    return note


def write_markdown(report: Report) -> str:
    protocols = sorted({e.protocol for e in report.entries if e.protocol})
    out = io.StringIO()
    out.write(f"# Sweep {report.name}\n\n")
    n_ok = sum(e.ok for e in report.entries)
    out.write(f"{n_ok} of {len(report.entries)} runs have results"
              + (f" (evaluation protocol: {', '.join(protocols)})" if protocols else "") + ". ")
    if report.grouped:
        out.write(_grouped_header(report))
    else:
        out.write("Each cell is mean ± 95% CI of the model's row; the best value of each metric is in bold "
                  f"({_goal_note(report)}).\n\n")
        out.write("One run per row (no replicate axis): the ± is the run's own evaluation interval, over its "
                  "eval repeats, not the spread from training seeds; replicate the sweep to rank its rows "
                  "(`mospa sweep run FILE --replicates 3`, docs/sweeps.md).\n\n")
    out.write(report.markdown)
    if any(not e.in_manifest for e in report.entries if e.ok):
        out.write("\n† not in sweep.json (a run of another version of the sweep file?)\n")
    out.write(_selection_note(report))
    missing = _missing(report)
    out.write("\n## Missing or failed runs\n\n")
    if not missing:
        out.write("None.\n")
    for e in missing:
        setting = " ".join(f"{k}={format_value(e.params[k])}" for k in report.settings if k in e.params)
        if report.grouped and e.name:
            setting = f"{e.name}" + (f" ({setting})" if setting else "")
        why = f": {e.error}" if e.error else ""
        log = f" (log: {e.id}/log.txt)" if (report.dir / e.id / "log.txt").is_file() else ""
        out.write(f"- `{e.id}` {e.state}{why}; {setting}{log}\n")
    if report.plots:
        out.write("\n## Plots\n\n")
        for p in report.plots:
            rel = p.relative_to(report.dir).as_posix()
            out.write(f"![{p.stem}]({rel})\n")
    return out.getvalue()


def _grouped_csv(report: Report, path: Path) -> None:
    """One ``row`` line per row (the mean over seeds, the seed interval, n, the difference from the
    reference with its interval and p-values), then one ``seed`` line per run (its own value and
    its within-run evaluation interval, ``<metric>_eval_ci``)."""
    val = _val_column(report)
    head = ["level", "row", "run", "name", report.axis or "replicate", "state"] + report.settings
    if val:
        head += [val, f"{val}_seed_ci"]
    per = ("", "_seed_ci", "_n", "_eval_ci", "_diff", "_diff_ci", "_p", "_p_holm", "_significant")
    for m in report.metrics:
        head += [m + suffix for suffix in per]
    head.append("best_in")

    def num(x: float | None) -> str:
        return "" if x is None or (isinstance(x, float) and math.isnan(x)) else repr(float(x))

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        width = len(report.settings) + (2 if val else 0)
        if report.real:
            row = ["real", "real motion", "", "", "", ""] + [""] * width
            for m in report.metrics:
                v = report.real.get(m)
                row += ["" if v is None else repr(v[0]), "", "", "" if v is None else num(v[1])] + [""] * 5
            w.writerow(row + [""])
        for g in report.groups:
            row = ["row", g.row, "", "", "", f"{g.n} of {len(g.entries)} done"]
            row += [format_value(g.params[k]) if k in g.params else "" for k in report.settings]
            if val:
                row += [num(g.val.mean if g.val else None), num(g.val.half if g.val else None)]
            for m in report.metrics:
                st, dm = g.stats.get(m), g.diffs.get(m)
                row += [num(st.mean if st else None), num(st.half if st else None), str(st.n) if st else "0", ""]
                if dm is not None:
                    row += [num(dm.diff), num(dm.half), num(dm.p), num(dm.p_holm), "true" if dm.significant else "false"]
                else:
                    row += ["", "", "", "", ""]
            row.append(";".join(m for m in report.metrics if g.row in report.group_best.get(m, ())))
            w.writerow(row)
            for e in g.entries:
                row = ["seed", g.row, e.id, e.name, "" if e.replicate is None else format_value(e.replicate), e.state]
                row += _setting_cells(report, e, labelled=False)
                if val:
                    row += [num(e.val), ""]
                for m in report.metrics:
                    v = e.metrics.get(m)
                    row += [num(v[0] if v else None), "", "", num(v[1] if v else None)] + [""] * 5
                w.writerow(row + [""])


def write_csv(report: Report, path: Path) -> None:
    if report.grouped:
        return _grouped_csv(report, path)
    val = _val_column(report)
    head = ["run", "state"] + report.settings + ([val] if val else [])
    for m in report.metrics:
        head += [m, f"{m}_ci"]
    head.append("best_in")
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        if report.real:
            row = ["real motion", ""] + [""] * len(report.settings) + ([""] if val else [])
            for m in report.metrics:
                v = report.real.get(m)
                row += ["" if v is None else repr(v[0]), "" if v is None or v[1] is None else repr(v[1])]
            w.writerow(row + [""])
        for e in report.entries:
            row = [e.id, e.state] + _setting_cells(report, e, labelled=False)
            if val:
                row.append("" if e.val is None else repr(e.val))
            for m in report.metrics:
                v = e.metrics.get(m)
                row += ["" if v is None else repr(v[0]), "" if v is None or v[1] is None else repr(v[1])]
            row.append(";".join(m for m in report.metrics if e.id in report.best.get(m, ())))
            w.writerow(row)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _plot_name(metric: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", metric).strip("_") or "metric"


def write_plots(report: Report) -> list[Path]:
    """One PNG per metric: a panel per swept setting, mean with CI error bars (grouped over seeds:
    each row's mean with its 95% seed interval, and every seed's value as a dot)."""
    ok = [e for e in report.entries if e.ok]
    if not ok or not report.metrics or not report.settings:
        return []
    if report.grouped:
        items = [(g.params, {m: (st.mean, st.half or 0.0) for m, st in g.stats.items()}, g.row,
                  {m: st.values for m, st in g.stats.items()}) for g in _shown_groups(report)]
        best_of = report.group_best
    else:
        items = [(e.params, e.metrics, e.id, {}) for e in ok]
        best_of = report.best
    import matplotlib  # lazy: matplotlib only when there are plots to write

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib, after choosing the Agg backend

    out_dir = report.dir / "plots"
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    words = {"min": "lower is better", "max": "higher is better", "real": "closest to real motion"}
    for m in report.metrics:
        n = len(report.settings)
        fig, axes = plt.subplots(1, n, figsize=(max(4.5, 4.2 * n), 3.6), squeeze=False)
        for ax, key in zip(axes[0], report.settings):
            pts = [(params.get(key), ms[m], k) for params, ms, k, _ in items if m in ms and key in params]
            seeds = {k: sv.get(m) for _, _, k, sv in items}
            if not pts:
                ax.set_visible(False)
                continue
            numeric = all(_is_number(x) for x, _, _ in pts)
            if numeric:
                pts.sort(key=lambda p: p[0])
                xs = [float(x) for x, _, _ in pts]
                labels = None
            else:
                cats: list[str] = []
                for x, _, _ in pts:
                    if format_value(x) not in cats:
                        cats.append(format_value(x))
                xs = [float(cats.index(format_value(x))) for x, _, _ in pts]
                labels = cats
            ys = [v[0] for _, v, _ in pts]
            err = [v[1] or 0.0 for _, v, _ in pts]
            unique_x = len(set(xs)) == len(xs)
            ax.errorbar(xs, ys, yerr=err, fmt="o-" if (numeric and unique_x) else "o", capsize=3, color="C0",
                        label="mean ± 95% seed interval" if report.grouped else None)
            dots = [(x, v) for x, (_, _, i) in zip(xs, pts) for v in (seeds.get(i) or [])]
            if dots:
                ax.plot([d[0] for d in dots], [d[1] for d in dots], ".", color="0.45", alpha=0.7, markersize=5,
                        label="seeds")
            best = [(x, y) for (x, y, (_, _, i)) in zip(xs, ys, pts) if i in best_of.get(m, ())]
            if best:
                ax.plot([b[0] for b in best], [b[1] for b in best], "*", color="C3", markersize=12, label="best")
            if key in PAPER_FID_BY_SETTING and m == "FID" and labels is not None:
                table = PAPER_FID_BY_SETTING[key]
                paper = [(i, table[c]) for i, c in enumerate(labels) if c in table]
                if paper:
                    # On their own axis: the paper's numbers are on SAM with the full budget, so
                    # they share the ordering question, not the scale, with a demo-size sweep.
                    ax2 = ax.twinx()
                    ax2.plot([p[0] for p in paper], [p[1] for p in paper], "x", color="0.3", label="paper (SAM)")
                    ax2.set_ylabel("paper FID (SAM)", color="0.3", fontsize=8)
                    ax2.tick_params(axis="y", labelsize=7, colors="0.3")
                    ax2.set_ylim(0, 1.25 * max(p[1] for p in paper))
                    ax2.legend(fontsize=7, loc="upper left")
            if m in report.real:
                ax.axhline(report.real[m][0], color="0.4", linestyle="--", linewidth=1, label="real motion")
            if labels is not None:
                ax.set_xticks(range(len(labels)))
                ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
            elif min(xs) > 0 and max(xs) / min(xs) > 20:
                ax.set_xscale("log")
            elif len(set(xs)) <= 10:
                ax.set_xticks(sorted(set(xs)))
                ax.set_xticklabels([format_value(x) for x in sorted({x for x, _, _ in pts})], fontsize=8)
            ax.set_xlabel(key)
            ax.set_ylabel(m)
            ax.grid(alpha=0.3)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
        goal = metric_goal(m)
        fig.suptitle(f"{report.name}: {m}" + (f" ({words[goal]})" if goal else "")
                     + (f"\nerror bars: 95% t-interval over {report.axis}" if report.grouped else ""), fontsize=10)
        fig.tight_layout()
        path = out_dir / f"{_plot_name(m)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def make_report(sweep_dir: str | Path, reference: str | None = None) -> Report:
    """Gather, then write report.md, report.csv and the plots into the sweep folder.
    ``reference``: the row differences are taken against (a replicated sweep; default ``full``)."""
    report = gather(sweep_dir, reference=reference)
    report.markdown = to_markdown(report)
    report.plots = write_plots(report)
    (report.dir / "report.md").write_text(write_markdown(report))
    write_csv(report, report.dir / "report.csv")
    return report


def sweep_report_command(dir: str | Path, reference: str | None = None) -> int:
    """``mospa sweep report DIR [--reference ROW]``: 0 when a report was written, 1 when no run has
    results yet, 2 when DIR is not a sweep folder or ROW is not one of its rows."""
    d = Path(dir)
    if not d.is_dir():
        print(f"mospa: error: {d} is not a folder", file=sys.stderr)
        return 2
    if not (d / "sweep.json").is_file() and not any(d.glob("*/eval.json")):
        inner = sorted(p.parent for p in d.glob("*/sweep.json"))
        hint = f"; sweeps inside it: {', '.join(str(p) for p in inner)}" if inner else ""
        print(f"mospa: error: {d} holds no sweep.json and no eval.json{hint}", file=sys.stderr)
        return 2
    if reference is not None:
        probe = gather(d, reference=reference)
        if probe.grouped and probe.reference is None:
            rows = ", ".join(g.row for g in probe.groups) or "none"
            print(f"mospa: error: --reference {reference}: no such row in {d} (rows: {rows})", file=sys.stderr)
            return 2
        if not probe.grouped:
            print(f"note: {d} has no replicate axis (one run per row): --reference {reference} compares nothing; "
                  f"replicate the sweep with mospa sweep run FILE --replicates 3", file=sys.stderr)
    report = make_report(d, reference=reference)
    print(f"sweep {report.name}: {d}")
    print(report.markdown, end="")
    print(_selection_note(report), end="")
    missing = _missing(report)
    if missing:
        print(f"\nmissing or failed ({len(missing)}):")
        for e in missing:
            setting = " ".join(f"{k}={format_value(e.params[k])}" for k in report.settings if k in e.params)
            label = f"  {e.name}" if report.grouped and e.name else ""
            print(f"  {e.id}{label}  {e.state}  {setting}" + (f"  ({e.error})" if e.error else ""))
    print(f"\nwrote {d / 'report.md'}, {d / 'report.csv'} and {len(report.plots)} plot(s) in {d / 'plots'}")
    return 0 if any(e.ok for e in report.entries) else 1


__all__: Sequence[str] = ("gather", "holm", "make_report", "metric_goal", "seed_interval", "sweep_report_command",
                          "welch", "PAPER_ABLATION_FID", "PAPER_TABLE2_FID")
