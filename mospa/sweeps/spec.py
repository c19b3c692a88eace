"""Sweep files in wandb's own format: parse, validate and expand them into runs, offline.

A sweep file is a standard wandb sweep configuration (``wandb sweep FILE`` accepts it as it
is)::

    name: ablation_paper
    program: mospa
    command: [mospa, run, ${args_no_hyphens}]
    method: grid                      # grid | random | bayes (bayes needs a wandb server)
    metric: {name: val/loss_unweighted, goal: minimize}   # always a val/ metric
    run_cap: 20                       # random: how many runs
    parameters:
      experiment: {value: paper}      # fixed settings: a single value
      model.latent_dim: {values: [256, 512]}
      optim.lr: {distribution: log_uniform_values, min: 3.0e-5, max: 3.0e-4}

Parameter names are flat dotted mospa config keys or group names (``experiment``, ``data``,
``ablation`` ...), so wandb's ``${args_no_hyphens}`` macro gives ``key=value`` overrides that
``mospa`` reads directly.

Expansion here (no server):

- ``grid``: the cartesian product of every parameter's values, in file order (the first
  parameter varies slowest). Continuous distributions are refused; ``int_uniform`` and
  ``q_uniform`` are enumerated as wandb's grid does.
- ``random``: ``run_cap`` points drawn from the distributions with a generator seeded by the
  sweep ``name`` and ``seed`` (the runner's ``--seed``, default 0), so the same file and seed
  always give the same runs and a re-run resumes them. Random floats are rounded to 6
  significant digits (readable overrides and folder names). Duplicate points are drawn again.
- ``bayes``: refused; it needs wandb's controller (``wandb sweep FILE`` + ``wandb agent ID``).

No selection on the test split: ``metric`` (what wandb's controller and ``mospa sweep report``
rank runs by) must be a validation metric (``val/...``), and a search (random, bayes) may not
run ``mospa run``, which scores the test split for every point: it runs ``mospa train``, and
the chosen configuration is scored on the test split once (the report says how).

Each run gets an id: the first 10 hex digits of the SHA-256 of its sorted overrides, so
reordering parameters in the file keeps the ids and changing any value makes a new run.

Replicates. A sweep's *replicate axis* is the parameter whose values are repeats of one
configuration rather than settings to compare: ``run.seed`` when the file has it (``values``,
wandb's ``min``/``max`` or mospa's ``range``), or the parameter a top-level ``replicates: KEY``
names. ``expand(sweep, replicates=N)`` (``mospa sweep run --replicates N``) sets that axis (or
``run.seed``) to the N seeds ``0 .. N-1`` without editing the file. Every run then belongs to a
*row* (its parameters without the axis) and is named ``<row>/seed<k>``; ``mospa sweep report``
groups a row's runs over the axis. A row is labelled by the value of the one setting that varies
(``no_genre``), by ``key=value,...`` when several do, ``point<i>`` for a random draw, and ``all``
when nothing but the axis varies.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml


class SweepError(ValueError):
    """A problem with a sweep file or a sweep command, phrased for the user."""


METHODS = ("grid", "random", "bayes")
# Methods that choose among their points (a grid is a table of named rows).
SEARCH_METHODS = ("random", "bayes")
VALIDATION_PREFIX = "val/"

# Top-level keys wandb's sweep configuration knows (https://docs.wandb.ai sweep-config-keys),
# plus the launch ones it also accepts. Anything else is a typo.
TOP_LEVEL_KEYS = (
    "name", "description", "program", "command", "method", "metric", "parameters",
    "early_terminate", "run_cap", "entity", "project", "controller", "job", "image_uri",
    "replicates",  # mospa's: which parameter is the replicate axis (wandb warns about it)
)

# The replicate axis when the file names none: the training seed.
DEFAULT_REPLICATE_AXIS = "run.seed"
# A row's label when nothing but the replicate axis varies.
SINGLE_ROW = "all"

DISTRIBUTIONS = (
    "constant", "categorical", "int_uniform", "uniform", "q_uniform",
    "log_uniform", "log_uniform_values", "q_log_uniform", "q_log_uniform_values",
    "inv_log_uniform", "inv_log_uniform_values",
    "normal", "q_normal", "log_normal", "q_log_normal", "beta", "q_beta",
)

# Keys the runner sets for every run; a sweep cannot set them itself.
RUNNER_KEYS = ("run.dir",)

BAYES_MESSAGE = (
    "method: bayes needs wandb's sweep controller, which runs on a wandb server: create the sweep "
    "with `wandb sweep {file}` and start agents with `wandb agent ENTITY/PROJECT/SWEEP_ID` "
    "(one per GPU: CUDA_VISIBLE_DEVICES=k wandb agent ...; see docs/sweeps.md). "
    "Offline, `mospa sweep run` expands method: grid and method: random."
)

_NAME_OK = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class Param:
    """One parameter of a sweep: its name and its validated wandb spec."""

    name: str
    kind: str  # one of DISTRIBUTIONS
    spec: Mapping[str, Any]

    @property
    def constant(self) -> bool:
        return self.kind == "constant"


@dataclass
class Run:
    """One point of a sweep: its parameter values (file order) and the overrides they give."""

    id: str
    params: dict[str, Any]
    overrides: list[str] = field(default_factory=list)
    index: int = 0  # position in the full expansion (before sharding)
    row: str = ""  # the row's label (its parameters without the replicate axis)
    replicate: Any = None  # the replicate axis's value (the seed), None without an axis
    name: str = ""  # <row>/seed<k> with a replicate axis, else the row

    def to_json(self) -> dict:
        out = {"id": self.id, "index": self.index, "params": self.params, "overrides": self.overrides}
        if self.row:
            out.update(row=self.row, name=self.name or self.row)
        if self.replicate is not None:
            out["replicate"] = self.replicate
        return out


@dataclass
class Sweep:
    name: str
    method: str
    params: list[Param]
    config: dict  # the file's content, as loaded
    path: Path | None = None
    command: list[str] = field(default_factory=list)
    program: str | None = None
    metric: dict | None = None
    run_cap: int | None = None
    replicates: str | None = None  # the file's `replicates:` (or --replicates's axis)
    replicates_flag: int | None = None  # --replicates N, when given

    @property
    def varying(self) -> list[str]:
        """Names of the parameters that can differ between runs."""
        return [p.name for p in self.params if not p.constant]

    @property
    def replicate_axis(self) -> str | None:
        return replicate_axis(self)


# ------------------------------------------------------------------ formatting and ids
def format_value(value: Any) -> str:
    """A parameter value as mospa (OmegaConf dotlist) reads it back: ``true``, ``1e-05``,
    ``[mfcc,rms]``. wandb's own ``f"{key}={value}"`` reads back to the same values."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(format_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{format_value(v)}" for k, v in value.items()) + "}"
    return str(value)


def overrides_of(params: Mapping[str, Any]) -> list[str]:
    return [f"{k}={format_value(v)}" for k, v in params.items()]


def run_id(overrides: Sequence[str], length: int = 10) -> str:
    """Stable id of a point: a hash of its sorted overrides."""
    blob = json.dumps(sorted(overrides), separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:length]


def safe_name(name: str) -> str:
    out = _NAME_OK.sub("_", str(name)).strip("._")
    return out or "sweep"


def _plain(value: Any) -> Any:
    """numpy scalars to Python, so values serialise and format the same way everywhere."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


# ------------------------------------------------------------------ parsing
def _check_value(pname: str, value: Any, where: str) -> None:
    if value is None:
        raise SweepError(
            f"parameter '{pname}': {where} is null; wandb would pass it as the string 'None'. "
            f"Leave the parameter out to keep the config's default"
        )
    if isinstance(value, dict):
        raise SweepError(f"parameter '{pname}': {where} is a mapping; use one flat dotted key per value")


def _param(name: str, spec: Any) -> Param:
    if not isinstance(spec, dict):
        raise SweepError(
            f"parameter '{name}' must be a mapping such as {{value: X}}, {{values: [...]}} or "
            f"{{distribution: uniform, min: A, max: B}}; got {spec!r}"
        )
    if "parameters" in spec:
        raise SweepError(
            f"parameter '{name}' has nested 'parameters'; write each one as a flat dotted key "
            f"instead (e.g. '{name}.x: {{value: 1}}'), which mospa reads as an override"
        )
    known = {"value", "values", "distribution", "min", "max", "q", "mu", "sigma", "a", "b", "probabilities", "range"}
    unknown = sorted(set(spec) - known)
    if unknown:
        raise SweepError(f"parameter '{name}': unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    if "range" in spec:
        spec = _range_spec(name, spec)
    dist = spec.get("distribution")
    if dist is None:
        if "value" in spec:
            dist = "constant"
        elif "values" in spec:
            dist = "categorical"
        elif "min" in spec and "max" in spec:
            both_int = all(isinstance(spec[k], int) and not isinstance(spec[k], bool) for k in ("min", "max"))
            dist = "int_uniform" if both_int else "uniform"
        elif "mu" in spec or "sigma" in spec:
            dist = "normal"
        else:
            raise SweepError(f"parameter '{name}': give value, values, min/max or a distribution")
    if dist not in DISTRIBUTIONS:
        raise SweepError(f"parameter '{name}': unknown distribution '{dist}'; known: {', '.join(DISTRIBUTIONS)}")
    s = dict(spec)
    if dist == "constant":
        if "value" not in s:
            raise SweepError(f"parameter '{name}': distribution constant needs 'value'")
        _check_value(name, s["value"], "value")
    elif dist == "categorical":
        vals = s.get("values")
        if not isinstance(vals, list) or not vals:
            raise SweepError(f"parameter '{name}': 'values' must be a non-empty list")
        for v in vals:
            _check_value(name, v, "one of its values")
        if len({format_value(v) for v in vals}) != len(vals):
            raise SweepError(f"parameter '{name}': 'values' has duplicates")
        if "probabilities" in s:
            p = s["probabilities"]
            if not isinstance(p, list) or len(p) != len(vals) or any(not isinstance(x, (int, float)) or x < 0 for x in p):
                raise SweepError(f"parameter '{name}': 'probabilities' must be {len(vals)} non-negative numbers")
            if not math.isclose(sum(p), 1.0, rel_tol=1e-6, abs_tol=1e-6):
                raise SweepError(f"parameter '{name}': 'probabilities' sum to {sum(p)}, not 1")
    elif dist in ("normal", "q_normal", "log_normal", "q_log_normal"):
        s.setdefault("mu", 0.0)
        s.setdefault("sigma", 1.0)
        if s["sigma"] <= 0:
            raise SweepError(f"parameter '{name}': sigma must be positive")
    elif dist in ("beta", "q_beta"):
        s.setdefault("a", 1.0)
        s.setdefault("b", 1.0)
    else:
        if "min" not in s or "max" not in s:
            raise SweepError(f"parameter '{name}': distribution {dist} needs min and max")
        for k in ("min", "max"):
            if not isinstance(s[k], (int, float)) or isinstance(s[k], bool):
                hint = ""
                if isinstance(s[k], str) and re.fullmatch(r"[-+]?\d+[eE][-+]?\d+", s[k]):
                    m, e = re.split("[eE]", s[k])
                    hint = f" (YAML reads {s[k]} as text: write {m}.0e{e})"
                raise SweepError(f"parameter '{name}': {k} must be a number, got {s[k]!r}{hint}")
        if s["min"] > s["max"]:
            raise SweepError(f"parameter '{name}': min {s['min']} is above max {s['max']}")
        if dist.endswith("_values") and s["min"] <= 0:
            raise SweepError(f"parameter '{name}': {dist} needs min > 0 (its values are sampled in log space)")
        if dist == "int_uniform" and not all(isinstance(s[k], int) for k in ("min", "max")):
            raise SweepError(f"parameter '{name}': int_uniform needs integer min and max")
    if dist.startswith("q_"):
        s.setdefault("q", 1)
        if s["q"] <= 0:
            raise SweepError(f"parameter '{name}': q must be positive")
    return Param(name=name, kind=dist, spec=s)


def _range_spec(name: str, spec: Mapping[str, Any]) -> dict:
    """mospa's ``range`` shorthand (Python's ``range``: ``N``, ``[start, stop]`` or ``[start, stop,
    step]``, stop excluded) as wandb's ``values``. wandb's own controller does not know it: a file
    that also goes to ``wandb sweep`` writes ``values`` or ``min``/``max`` instead."""
    others = sorted(set(spec) - {"range"})
    if others:
        raise SweepError(f"parameter '{name}': 'range' stands alone (it gives the values); drop {', '.join(others)}")
    r = spec["range"]
    args = r if isinstance(r, list) else [r]
    if not 1 <= len(args) <= 3 or not all(isinstance(a, int) and not isinstance(a, bool) for a in args):
        raise SweepError(f"parameter '{name}': range must be N, [start, stop] or [start, stop, step] (integers); got {r!r}")
    if len(args) == 3 and args[2] == 0:
        raise SweepError(f"parameter '{name}': range step cannot be 0")
    values = list(range(*args))
    if not values:
        raise SweepError(f"parameter '{name}': range {r!r} is empty")
    return {"values": values}


def replicate_axis(sweep: Sweep) -> str | None:
    """The sweep's replicate axis: the parameter ``replicates:`` names, else ``run.seed`` when it
    is a parameter, else None."""
    if sweep.replicates:
        return sweep.replicates
    return DEFAULT_REPLICATE_AXIS if any(p.name == DEFAULT_REPLICATE_AXIS for p in sweep.params) else None


def with_replicates(sweep: Sweep, n: int | None) -> Sweep:
    """The sweep with its replicate axis (or ``run.seed``) set to the ``n`` seeds ``0 .. n-1``
    (``mospa sweep run --replicates N``); the sweep itself when ``n`` is None."""
    if n is None:
        return sweep
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise SweepError(f"--replicates must be a positive integer; got {n!r}")
    axis = replicate_axis(sweep) or DEFAULT_REPLICATE_AXIS
    seeds = Param(name=axis, kind="categorical", spec={"values": list(range(n))})
    params = [seeds if p.name == axis else p for p in sweep.params]
    if not any(p.name == axis for p in sweep.params):
        params.append(seeds)  # last: it varies fastest, so a row's seeds come together
    return replace(sweep, params=params, replicates=axis, replicates_flag=n)


def parse(config: Mapping[str, Any], path: str | Path | None = None) -> Sweep:
    """Validate a sweep configuration (a loaded YAML mapping)."""
    if not isinstance(config, Mapping):
        raise SweepError(f"{path or 'sweep'}: the file must hold a mapping at the top level")
    unknown = sorted(set(config) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise SweepError(
            f"{path or 'sweep'}: unknown top-level key(s) {', '.join(unknown)}; wandb knows "
            f"{', '.join(TOP_LEVEL_KEYS)}"
        )
    method = config.get("method")
    if method not in METHODS:
        raise SweepError(f"{path or 'sweep'}: method must be one of {', '.join(METHODS)}; got {method!r}")
    params_cfg = config.get("parameters")
    if not isinstance(params_cfg, Mapping) or not params_cfg:
        raise SweepError(f"{path or 'sweep'}: 'parameters' must be a non-empty mapping")
    params = []
    for name, spec in params_cfg.items():
        name = str(name)
        if name in RUNNER_KEYS:
            raise SweepError(f"parameter '{name}' is set by the runner for each run (its own folder); leave it out")
        if "=" in name or " " in name:
            raise SweepError(f"parameter name '{name}' cannot contain '=' or spaces")
        params.append(_param(name, spec))
    command = config.get("command")
    if command is None:
        command = ["${env}", "${interpreter}", "${program}", "${args}"]  # wandb's default
    if not isinstance(command, list) or not command:
        raise SweepError(f"{path or 'sweep'}: 'command' must be a non-empty list")
    run_cap = config.get("run_cap")
    if run_cap is not None and (not isinstance(run_cap, int) or isinstance(run_cap, bool) or run_cap < 1):
        raise SweepError(f"{path or 'sweep'}: run_cap must be a positive integer; got {run_cap!r}")
    metric = config.get("metric")
    if metric is not None and (not isinstance(metric, Mapping) or "name" not in metric):
        raise SweepError(f"{path or 'sweep'}: metric must be a mapping with a name (and goal)")
    if metric is not None and metric.get("goal", "minimize") not in ("minimize", "maximize"):
        raise SweepError(f"{path or 'sweep'}: metric.goal must be minimize or maximize")
    if metric is not None and not str(metric["name"]).startswith(VALIDATION_PREFIX):
        raise SweepError(
            f"{path or 'sweep'}: metric {metric['name']} is not a validation metric; a sweep selects on the "
            f"validation split ({VALIDATION_PREFIX}..., e.g. val/FID with train.evaluator set, or "
            f"val/loss_unweighted), and the test split is scored once, for the chosen configuration"
        )
    if method in SEARCH_METHODS and _mospa_subcommand(command, config.get("program")) == "run":
        raise SweepError(
            f"{path or 'sweep'}: a search (method {method}) must not score the test split for every point: "
            f"its command runs 'mospa run'; use 'mospa train' (runs are ranked on {metric['name'] if metric else 'val/...'}), "
            f"then score the chosen run once ('mospa sweep report' prints the command)"
        )
    replicates = config.get("replicates")
    if replicates is not None and (not isinstance(replicates, str) or not any(p.name == replicates for p in params)):
        raise SweepError(
            f"{path or 'sweep'}: replicates must name one of the parameters (the replicate axis, e.g. "
            f"replicates: data.synth.seed); got {replicates!r}. Without it the axis is {DEFAULT_REPLICATE_AXIS} "
            f"when that is a parameter"
        )
    name = config.get("name") or (Path(path).stem if path else "sweep")
    return Sweep(
        name=safe_name(str(name)), method=str(method), params=params, config=dict(config),
        path=Path(path) if path else None, command=[str(c) for c in command],
        program=None if config.get("program") is None else str(config["program"]),
        metric=dict(metric) if metric else None, run_cap=run_cap, replicates=replicates,
    )


def _mospa_subcommand(command: Sequence[Any], program: Any = None) -> str | None:
    """The mospa subcommand a command template runs (``run``, ``train``), or None."""
    words = [str(w) for w in command]
    for i, w in enumerate(words[:-1]):
        if (w == "mospa" or (w == "${program}" and str(program) == "mospa")
                or (w == "mospa.cli" and words[i - 1:i] == ["-m"])):
            return words[i + 1]
    return None


MOSPA_ONLY = (
    "mospa sweep run runs only mospa commands; to run another program use wandb's own agent "
    "(wandb agent), which runs it only when you start it"
)
_PYTHONS = ("${interpreter}", "python", "python3")


def check_runs_mospa(sweep: Sweep) -> None:
    """Refuse (SweepError) a sweep whose command would run anything but mospa.

    Allowed, after an optional ``${env}``: ``mospa``, ``${program}`` with ``program: mospa``,
    ``${interpreter} ${program}`` with ``program: mospa`` (wandb's default command), or
    ``${interpreter}``/``python``/``python3`` ``-m mospa`` (or ``-m mospa.cli``); then the mospa
    subcommand as a plain word, then its arguments (words and wandb's macros)."""
    words = [str(w) for w in sweep.command]
    program = sweep.program
    where = sweep.path or "sweep"
    shown = f"'{' '.join(words)}'"
    if program is not None and "${program}" in words:
        shown += f" with program {program!r}"
    i = 1 if words[:1] == ["${env}"] else 0
    head = words[i:]
    is_mospa = program == "mospa"
    if head[:1] == ["mospa"] or (head[:1] == ["${program}"] and is_mospa):
        n = 1
    elif head[:1] and head[0] in _PYTHONS and head[1:2] == ["${program}"] and is_mospa:
        n = 2
    elif head[:1] and head[0] in _PYTHONS and head[1:2] == ["-m"] and head[2:3] in (["mospa"], ["mospa.cli"]):
        n = 3
    else:
        if head[:1] == ["${program}"] or (head[:1] and head[0] in _PYTHONS and head[1:2] == ["${program}"]):
            runs = repr(program) if program is not None else "no program (the file names none)"
        elif head[:1] and head[0] in _PYTHONS:
            runs = f"Python with {' '.join(head[1:2]) or 'no script'!r}"
        else:
            runs = repr(head[0]) if head else "nothing"
        raise SweepError(f"{where}: its command {shown} runs {runs}, not mospa; {MOSPA_ONLY}")
    sub = head[n] if len(head) > n else None
    if sub is None or sub.startswith("-") or "${" in sub:
        raise SweepError(
            f"{where}: its command {shown} gives mospa no subcommand (wandb's default command "
            f"${{env}} ${{interpreter}} ${{program}} ${{args}} gives it none); write e.g. "
            f"command: [mospa, train, ${{args_no_hyphens}}]"
        )


def metric_name(sweep: Sweep) -> str | None:
    """The sweep's selection metric (a val/ key), or None when the file names none."""
    return str(sweep.metric["name"]) if sweep.metric and sweep.metric.get("name") else None


def load(path: str | Path, any_program: bool = False) -> Sweep:
    """Read and validate a sweep YAML file.

    A sweep file is data someone may have shared: unless ``any_program`` (for Python callers
    that wrote the file themselves), its command must run mospa (see `check_runs_mospa`)."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file not found: {path}")
    try:
        # safe_load is what `wandb sweep` uses: the same file means the same values here.
        config = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise SweepError(f"cannot parse {path}: {e}") from None
    if config is None:
        raise SweepError(f"{path} is empty")
    sweep = parse(config, path)
    if not any_program:
        check_runs_mospa(sweep)
    return sweep


# ------------------------------------------------------------------ expansion
def _grid_values(p: Param) -> list:
    s = p.spec
    if p.kind == "constant":
        return [s["value"]]
    if p.kind == "categorical":
        return list(s["values"])
    if p.kind == "int_uniform":
        return list(range(int(s["min"]), int(s["max"]) + 1))
    if p.kind == "q_uniform":
        q = s["q"]
        lo = math.ceil(s["min"] / q - 1e-9)
        hi = math.floor(s["max"] / q + 1e-9)
        vals = [k * q for k in range(lo, hi + 1)]
        return [int(v) if isinstance(q, int) else round(v, 12) for v in vals]
    raise SweepError(
        f"parameter '{p.name}': method grid needs discrete values (value, values, int_uniform or "
        f"q_uniform), not a {p.kind} distribution; use method: random"
    )


def _quantise(x: float, q: float) -> Any:
    v = round(x / q) * q
    return int(v) if isinstance(q, int) else float(v)


def _round6(x: float) -> float:
    return float(f"{float(x):.6g}")


def sample_param(p: Param, rng: np.random.Generator) -> Any:
    """One draw from a parameter's distribution (wandb's semantics)."""
    s, k = p.spec, p.kind
    if k == "constant":
        return s["value"]
    if k == "categorical":
        vals = s["values"]
        idx = int(rng.choice(len(vals), p=s.get("probabilities")))
        return vals[idx]
    if k == "int_uniform":
        return int(rng.integers(int(s["min"]), int(s["max"]) + 1))
    if k in ("uniform", "q_uniform"):
        x = rng.uniform(s["min"], s["max"])
        return _quantise(x, s["q"]) if k == "q_uniform" else _round6(x)
    if k in ("log_uniform", "q_log_uniform"):  # min/max are natural logs of the bounds
        x = math.exp(rng.uniform(s["min"], s["max"]))
        return _quantise(x, s["q"]) if k == "q_log_uniform" else _round6(x)
    if k in ("log_uniform_values", "q_log_uniform_values"):  # min/max are the bounds themselves
        x = math.exp(rng.uniform(math.log(s["min"]), math.log(s["max"])))
        return _quantise(x, s["q"]) if k == "q_log_uniform_values" else _round6(x)
    if k == "inv_log_uniform":  # 1/x log-uniform with log-space bounds
        return _round6(math.exp(-rng.uniform(s["min"], s["max"])))
    if k == "inv_log_uniform_values":
        return _round6(1.0 / math.exp(rng.uniform(math.log(s["min"]), math.log(s["max"]))))
    if k in ("normal", "q_normal"):
        x = rng.normal(s["mu"], s["sigma"])
        return _quantise(x, s["q"]) if k == "q_normal" else _round6(x)
    if k in ("log_normal", "q_log_normal"):
        x = math.exp(rng.normal(s["mu"], s["sigma"]))
        return _quantise(x, s["q"]) if k == "q_log_normal" else _round6(x)
    if k in ("beta", "q_beta"):
        x = rng.beta(s["a"], s["b"])
        return _quantise(x, s["q"]) if k == "q_beta" else _round6(x)
    raise SweepError(f"parameter '{p.name}': cannot sample {k}")  # pragma: no cover


def random_seed(name: str, seed: int) -> int:
    """The generator seed of a random sweep: its name and the runner's --seed, hashed."""
    return int.from_bytes(hashlib.sha256(f"{name}\0{int(seed)}".encode()).digest()[:8], "little")


def _make_run(params: dict[str, Any], index: int) -> Run:
    params = {k: _plain(v) for k, v in params.items()}
    ov = overrides_of(params)
    return Run(id=run_id(ov), params=params, overrides=ov, index=index)


def _label_text(text: str) -> str:
    """A row label usable in a run name, a wandb group and a folder: no '/' and no spaces."""
    return re.sub(r"[\s/]+", "_", text).strip() or SINGLE_ROW


def row_label(params: Mapping[str, Any], keys: Sequence[str]) -> str:
    if not keys:
        return SINGLE_ROW
    if len(keys) == 1:
        return _label_text(format_value(params[keys[0]]))
    return _label_text(",".join(f"{k}={format_value(params[k])}" for k in keys))


def replicate_name(row: str, value: Any) -> str:
    return f"{row}/seed{format_value(value)}"


def _name_rows(sweep: Sweep, runs: list[Run], labels: Sequence[str] | None = None) -> list[Run]:
    """Give every run its row, replicate and name. ``labels``: one per run (random draws)."""
    axis = replicate_axis(sweep)
    keys = [k for k in sweep.varying if k != axis]
    by_label: dict[str, str] = {}
    for i, r in enumerate(runs):
        base = {k: v for k, v in r.params.items() if k != axis}
        key = run_id(overrides_of(base))
        label = labels[i] if labels is not None else row_label(r.params, keys)
        if by_label.setdefault(label, key) != key:  # two rows, one label (after cleaning): keep them apart
            label = f"{label}-{key[:6]}"
        r.row = label
        r.replicate = r.params.get(axis) if axis else None
        r.name = replicate_name(label, r.replicate) if axis else label
    return runs


def expand(sweep: Sweep, seed: int = 0, replicates: int | None = None) -> list[Run]:
    """Every run of the sweep, in a stable order, each with its row and name.

    ``replicates``: set the replicate axis (or ``run.seed``) to that many seeds (`with_replicates`)."""
    sweep = with_replicates(sweep, replicates)
    if sweep.method == "bayes":
        raise SweepError(BAYES_MESSAGE.format(file=sweep.path or "FILE"))
    axis = replicate_axis(sweep)
    if sweep.method == "grid":
        names = [p.name for p in sweep.params]
        grids = [_grid_values(p) for p in sweep.params]
        runs = [_make_run(dict(zip(names, combo)), i) for i, combo in enumerate(itertools.product(*grids))]
        if sweep.run_cap is not None:
            runs = runs[: sweep.run_cap]
        return _name_rows(sweep, runs)
    # random
    if sweep.run_cap is None:
        raise SweepError(
            f"{sweep.path or 'sweep'}: method random needs run_cap (how many runs) to expand offline"
        )
    rng = np.random.default_rng(random_seed(sweep.name, seed))
    drawn = [p for p in sweep.params if p.name != axis]
    runs: list[Run] = []
    seen: set[str] = set()
    tries = 0
    while len(runs) < sweep.run_cap and tries < 100 * sweep.run_cap:
        tries += 1
        run = _make_run({p.name: sample_param(p, rng) for p in drawn}, len(runs))
        if run.id in seen:
            continue  # the same point twice would share one folder: draw again
        seen.add(run.id)
        runs.append(run)
    labels = [f"point{i + 1}" for i in range(len(runs))]
    if axis is None:
        return _name_rows(sweep, runs, labels)
    # Every drawn point once per replicate (the axis is not drawn: each point gets every seed).
    spec = next(p for p in sweep.params if p.name == axis)
    values = _grid_values(spec) if spec.kind in ("constant", "categorical", "int_uniform", "q_uniform") else None
    if values is None:
        raise SweepError(f"replicate axis '{axis}': give its seeds as values, min/max (integers) or range")
    out, out_labels = [], []
    for label, base in zip(labels, runs):
        for v in values:
            params = dict(base.params)
            params[axis] = v
            out.append(_make_run(params, len(out)))
            out_labels.append(label)
    return _name_rows(sweep, out, out_labels)


def shard(runs: Sequence[Run], spec: str | tuple[int, int] | None) -> list[Run]:
    """``i/n`` (1-based): every n-th run starting at the i-th, so n machines split a sweep."""
    if spec is None:
        return list(runs)
    i, n = parse_shard(spec) if isinstance(spec, str) else spec
    return list(runs[i - 1 :: n])


def parse_shard(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", str(text))
    if not m:
        raise SweepError(f"--shard must look like i/n (e.g. 1/3); got {text!r}")
    i, n = int(m.group(1)), int(m.group(2))
    if n < 1 or not 1 <= i <= n:
        raise SweepError(f"--shard {text}: need 1 <= i <= n")
    return i, n
