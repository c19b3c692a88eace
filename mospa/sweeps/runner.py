"""``mospa sweep run FILE``: run a wandb-format sweep on this machine, with no server.

Each point of the sweep is its own subprocess, built from the file's ``command`` template
(wandb's macros; a leading ``mospa`` becomes ``python -m mospa.cli`` of this interpreter), with
its own folder ``<out>/<sweep name>/<run id>`` passed as ``run.dir=``. Its output goes to
``log.txt`` there and its state to ``status.json``. A run is done when its command exits 0
and left its results: ``eval.json`` (``mospa run``), or the sweep's validation metric in its
``metrics.csv`` (``mospa train``: a search scores no test split); running the same command again skips done runs, re-runs
the others with ``train.resume=last`` (so a killed run continues from its checkpoint) and
retries a crash up to ``--retries`` times. One failing run never stops the others.

A sweep file may come from anyone, so it runs only mospa: a command that would run another
program (``/bin/sh -c ...``, ``program: train.py``) is refused before anything starts; wandb's
own agent runs such sweeps, when its user starts it.

The command line is ``mospa sweep run`` / ``mospa sweep report`` in :mod:`mospa.cli`.

Extra ``key=value`` words after the flags (``args.overrides``) go to every run, after the
sweep's own parameters: machine-specific settings such as ``data.root=/data/SAM``. They are
not part of the run ids, so the same sweep keeps its ids on every machine.

Replicates (``--replicates N``, or a replicate axis in the file: ``run.seed``, see
:mod:`mospa.sweeps.spec`): each (row, seed) is one run like any other (its own id, folder,
resume and retries), named ``<row>/seed<k>``. For wandb's grouped view every run of a
replicated sweep logs ``group=<sweep>/<row>``, ``name=<row>/seed<k>``, the sweep's name as a tag
and (through ``WANDB_JOB_TYPE``) ``job_type=<row>``; the seed is in its config (``run.seed``). A
sweep without a replicate axis keeps ``group=<sweep>`` (each row is one run) and gets the job type.
"""

from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from queue import Empty, Queue
from typing import Any, Sequence

import yaml

from mospa.sweeps.spec import (Run, Sweep, SweepError, expand, format_value, load, metric_name, parse_shard,
                               replicate_axis, shard as take_shard, with_replicates)
from mospa.utils.io import write_text_atomic

DEFAULT_OUT = "runs/sweeps"
DEFAULT_RETRIES = 1
LOG_TAIL_LINES = 10
# wandb's limits on a run's job type and group (longer ones are refused by its server).
WANDB_JOB_TYPE_MAX = 64
WANDB_GROUP_MAX = 128

STATUS_FILE = "status.json"
EVAL_FILE = "eval.json"
LOG_FILE = "log.txt"
MANIFEST_FILE = "sweep.json"
METRICS_FILE = "metrics.csv"

_ARG_MACROS = (
    "args", "args_no_hyphens", "args_no_equals", "args_no_boolean_flags", "args_json",
    "args_json_file", "args_append_hydra", "args_override_hydra",
)
_ENVVAR = re.compile(r"\$\{envvar:([A-Za-z0-9_]*)\}")
_MACRO = re.compile(r"\$\{([A-Za-z_:0-9]+)\}")


def _now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


def _write_json(path: Path, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, default=str) + "\n")


def read_json(path: Path) -> Any | None:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def valid_eval(run_dir: Path) -> bool:
    data = read_json(Path(run_dir) / EVAL_FILE)
    return isinstance(data, dict) and isinstance(data.get("rows"), list)


def validation_value(run_dir: Path, metric: str | None) -> tuple[float, int | None] | None:
    """The last value of ``metric`` (a ``val/`` key) in the run's ``metrics.csv`` (the value
    wandb keeps in a run's summary), with its epoch; None when it was never logged."""
    path = Path(run_dir) / METRICS_FILE
    if not metric or not path.is_file():
        return None
    last = None
    try:
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                try:
                    v = float(row.get(metric) or "nan")
                except ValueError:
                    continue
                if math.isfinite(v):
                    epoch = row.get("epoch")
                    last = (v, int(float(epoch)) if epoch not in (None, "") else None)
    except OSError:
        return None
    return last


def has_results(run_dir: Path, metric: str | None = None) -> bool:
    """A readable eval.json, or the sweep's validation metric logged in metrics.csv."""
    return valid_eval(run_dir) or validation_value(run_dir, metric) is not None


def is_done(run_dir: Path, metric: str | None = None) -> bool:
    """Done: status says so and its results are there (see `has_results`)."""
    st = read_json(Path(run_dir) / STATUS_FILE)
    return isinstance(st, dict) and st.get("state") == "done" and has_results(run_dir, metric)


def log_tail(run_dir: Path, lines: int = LOG_TAIL_LINES) -> list[str]:
    path = Path(run_dir) / LOG_FILE
    try:
        with open(path, "rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 64 * 1024))
            text = fh.read().decode("utf-8", errors="replace")
    except OSError:
        return []
    out = [ln.rstrip() for ln in text.replace("\r", "\n").splitlines() if ln.strip()]
    return out[-lines:]


# ------------------------------------------------------------------ the command of one run
def wandb_mode() -> str:
    """How runs launched here log to wandb: offline (no server needed; ``wandb sync`` later)
    unless the environment says ``WANDB_MODE=online`` (or ``disabled``)."""
    mode = os.environ.get("WANDB_MODE", "").strip().lower()
    return mode if mode in ("online", "offline", "disabled") else "offline"


def run_args(sweep: Sweep, run: Run, run_dir: Path, extra: Sequence[str] = (), resume: bool = False) -> list[tuple[str, str]]:
    """The ``(key, value)`` pairs a run's command gets: the sweep's parameters, then the
    command line's extra overrides, then what the runner sets (folder, wandb group and mode,
    resume). Later pairs win in mospa's composition."""
    pairs = [(k, format_value(v)) for k, v in run.params.items()]
    for tok in extra:
        if "=" not in tok:
            raise SweepError(f"extra override '{tok}' is not of the form key=value")
        k, v = tok.split("=", 1)
        if k in ("run.dir",):
            raise SweepError("run.dir is set by the runner for each run; use --out to choose where runs go")
        pairs.append((k, v))
    pairs.append(("run.dir", str(run_dir)))
    replicated = run.replicate is not None or replicate_axis(sweep) is not None
    if "logger.wandb.group" not in run.params:
        # wandb's 'group by': one group per row of a replicated sweep (its seeds), else the sweep
        group = f"{sweep.name}/{run.row}" if replicated and run.row else sweep.name
        pairs.append(("logger.wandb.group", group[:WANDB_GROUP_MAX]))
    if replicated:
        if "logger.wandb.tags" not in run.params:
            pairs.append(("logger.wandb.tags", format_value([sweep.name])))
        if "logger.wandb.name" not in run.params and run.name:
            pairs.append(("logger.wandb.name", run.name))
    pairs.append(("logger.wandb.mode", wandb_mode()))
    if resume:
        pairs.append(("train.resume", "last"))
    return pairs


def _macro_values(pairs: Sequence[tuple[str, str]], run_dir: Path) -> dict[str, list[str]]:
    def typed(v: str) -> Any:
        try:
            return yaml.safe_load(v)
        except yaml.YAMLError:
            return v

    as_dict = {k: typed(v) for k, v in pairs}
    no_bool = []
    for k, v in pairs:
        tv = as_dict.get(k)
        if isinstance(tv, bool):
            if tv:
                no_bool.append(f"--{k}")
        else:
            no_bool.append(f"--{k}={v}")
    vals = {
        "args": [f"--{k}={v}" for k, v in pairs],
        "args_no_hyphens": [f"{k}={v}" for k, v in pairs],
        "args_no_equals": [x for k, v in pairs for x in (f"--{k}", v)],
        "args_no_boolean_flags": no_bool,
        "args_json": [json.dumps(as_dict)],
        "args_append_hydra": [f"+{k}={v}" for k, v in pairs],
        "args_override_hydra": [f"++{k}={v}" for k, v in pairs],
    }
    vals["args_json_file"] = [str(run_dir / "args.json")]
    return vals


def build_command(sweep: Sweep, pairs: Sequence[tuple[str, str]], run_dir: Path) -> list[str]:
    """The file's ``command`` with wandb's macros filled in for one run.

    ``${env}`` is dropped, ``${interpreter}`` is this Python, ``${program}`` the file's program,
    ``${envvar:NAME}`` the environment variable; a leading ``mospa`` (or ``python``) becomes this
    interpreter, so the venv that runs the sweep also runs its points; ``mospa``, ``${interpreter}
    ${program}`` with ``program: mospa`` and ``python -m mospa`` all become ``python -m mospa.cli``.
    Which programs may run at all is `spec.check_runs_mospa`'s call, made when the file is loaded."""
    vals = _macro_values(pairs, run_dir)
    cmd: list[str] = []
    has_args = False
    for tok in sweep.command:
        tok = _ENVVAR.sub(lambda m: os.environ.get(m.group(1), m.group(1)), str(tok))
        m = re.fullmatch(r"\$\{([A-Za-z_0-9]+)\}", tok)
        if m:
            name = m.group(1)
            if name == "env":
                continue
            if name == "interpreter":
                cmd.append(sys.executable)
            elif name == "program":
                if not sweep.program:
                    raise SweepError(f"{sweep.path or 'sweep'}: 'command' uses ${{program}} but the file has no 'program'")
                cmd.append(sweep.program)
            elif name in vals:
                has_args = True
                if name == "args_json_file":
                    run_dir.mkdir(parents=True, exist_ok=True)
                    (run_dir / "args.json").write_text(vals["args_json"][0])
                cmd.extend(vals[name])
            else:
                raise SweepError(f"{sweep.path or 'sweep'}: unknown macro ${{{name}}} in 'command'")
            continue
        if _MACRO.search(tok):
            raise SweepError(f"{sweep.path or 'sweep'}: macro inside a word in 'command': {tok!r} (give it its own list item)")
        cmd.append(tok)
    if not has_args:
        raise SweepError(
            f"{sweep.path or 'sweep'}: 'command' has no arguments macro (e.g. ${{args_no_hyphens}}), so a run "
            f"could not be given its parameters and folder"
        )
    if cmd and cmd[0] in ("python", "python3"):
        cmd = [sys.executable] + cmd[1:]
    if cmd and cmd[0] == "mospa":
        cmd = [sys.executable, "-m", "mospa.cli"] + cmd[1:]
    elif cmd[:2] == [sys.executable, "mospa"] and sweep.program == "mospa":
        # ${interpreter} ${program} with program: mospa (wandb's default command): the mospa CLI,
        # never a file or folder called mospa in the working directory
        cmd = [sys.executable, "-m", "mospa.cli"] + cmd[2:]
    elif cmd[:3] == [sys.executable, "-m", "mospa"]:
        cmd = [sys.executable, "-m", "mospa.cli"] + cmd[3:]  # the package has no __main__
    return cmd


# ------------------------------------------------------------------ per-run locking
class _RunLock:
    """An exclusive lock on a run folder (flock: released if the process dies), so two runners
    sharing a folder never launch the same run twice."""

    def __init__(self, run_dir: Path):
        self.path = run_dir / ".lock"
        self.fh = None

    def acquire(self) -> bool:
        import fcntl  # lazy: POSIX only; the rest of the module imports anywhere

        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.fh.close()
            self.fh = None
            return False
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"{socket.gethostname()} {os.getpid()}\n")
        self.fh.flush()
        return True

    def release(self) -> None:
        if self.fh is not None:
            import fcntl  # lazy: POSIX only, as in acquire

            fcntl.flock(self.fh.fileno(), fcntl.LOCK_UN)
            self.fh.close()
            self.fh = None


# ------------------------------------------------------------------ running
@dataclass
class Outcome:
    run: Run
    state: str  # done | failed | skipped | busy | interrupted
    attempts: int = 0
    returncode: int | None = None
    seconds: float = 0.0
    error: str | None = None
    tail: list[str] = field(default_factory=list)


class SweepRunner:
    """Runs a list of sweep points with N worker threads, each launching one subprocess at a time."""

    def __init__(
        self, sweep: Sweep, runs: Sequence[Run], sweep_dir: Path, workers: int = 1,
        gpus: Sequence[str] | None = None, retries: int = DEFAULT_RETRIES, extra: Sequence[str] = (),
        cwd: Path | None = None, console=None,
    ):
        self.sweep = sweep
        self.runs = list(runs)
        self.sweep_dir = Path(sweep_dir)
        self.workers = max(1, int(workers))
        self.gpus = list(gpus or [])
        self.retries = max(0, int(retries))
        self.extra = list(extra)
        self.cwd = Path(cwd) if cwd else Path.cwd()
        self.console = console or _console()
        self._stop = threading.Event()
        self._procs: dict[int, subprocess.Popen] = {}
        self._lock = threading.Lock()
        self.results: list[Outcome] = []
        self.metric = metric_name(sweep)

    # -- output
    def _say(self, text: str) -> None:
        self.console.print(text, markup=False, highlight=False, soft_wrap=True)

    def _setting(self, run: Run) -> str:
        keys = self.sweep.varying or list(run.params)
        text = " ".join(f"{k}={format_value(run.params[k])}" for k in keys if k in run.params)
        return f"{run.name}  {text}" if replicate_axis(self.sweep) and run.name else text

    # -- environment of a run
    def _env(self, worker: int, run: Run | None = None) -> dict[str, str]:
        env = dict(os.environ)
        env.pop("MOSPA_RUN_DIR", None)  # each run has its own run.dir; never inherit one
        env["PYTHONUNBUFFERED"] = "1"
        env["MOSPA_SWEEP"] = self.sweep.name
        if run is not None and run.row:
            # wandb reads its job type from here (mospa's logger config has no job_type key)
            env["WANDB_JOB_TYPE"] = run.row[:WANDB_JOB_TYPE_MAX]
        if self.gpus:
            env["CUDA_VISIBLE_DEVICES"] = str(self.gpus[worker % len(self.gpus)])
        if self.workers > 1:
            # N runs share the CPU: split its cores unless the user already chose.
            per = str(max(1, (os.cpu_count() or 1) // self.workers))
            for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
                env.setdefault(var, per)
        return env

    # -- one run
    def _execute(self, run: Run, worker: int) -> Outcome:
        run_dir = self.sweep_dir / run.id
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = _RunLock(run_dir)
        if not lock.acquire():
            return Outcome(run, "busy", error="another runner holds this run's lock (running elsewhere?)")
        status_path = run_dir / STATUS_FILE
        status: dict = {}
        t_start = time.monotonic()
        try:
            if is_done(run_dir, self.metric):
                st = read_json(status_path) or {}
                return Outcome(run, "skipped", attempts=int(st.get("attempts", 0)))
            old = read_json(status_path)
            status = old if isinstance(old, dict) else {}
            status.setdefault("attempts", 0)
            status.setdefault("history", [])
            status.update(id=run.id, sweep=self.sweep.name, params=run.params, overrides=run.overrides,
                          **_naming(run))
            outcome: Outcome | None = None
            for attempt in range(self.retries + 1):
                if self._stop.is_set():
                    break
                resume = int(status["attempts"]) > 0
                pairs = run_args(self.sweep, run, run_dir, self.extra, resume=resume)
                cmd = build_command(self.sweep, pairs, run_dir)
                env = self._env(worker, run)
                status["attempts"] = int(status["attempts"]) + 1
                status.update(
                    state="running", returncode=None, started=_now(), ended=None, error=None,
                    command=cmd, extra_overrides=self.extra, host=socket.gethostname(),
                    gpu=env.get("CUDA_VISIBLE_DEVICES") if self.gpus else None, resumed=resume,
                )
                _write_json(status_path, status)
                gpu_note = f" gpu {env['CUDA_VISIBLE_DEVICES']}" if self.gpus else ""
                self._say(f"[start] {run.id}  worker {worker}{gpu_note}  attempt {status['attempts']}"
                          f"{' (resume)' if resume else ''}  {self._setting(run)}")
                t0 = time.monotonic()
                with open(run_dir / LOG_FILE, "a") as log:
                    log.write(f"\n===== {_now()} attempt {status['attempts']}{' (resume)' if resume else ''}"
                              f" on {socket.gethostname()}{gpu_note}\n===== {' '.join(cmd)}\n")
                    log.flush()
                    proc = subprocess.Popen(
                        cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                        env=env, cwd=str(self.cwd), start_new_session=True,
                    )
                    with self._lock:
                        self._procs[proc.pid] = proc
                    try:
                        rc = proc.wait()
                    finally:
                        with self._lock:
                            self._procs.pop(proc.pid, None)
                secs = time.monotonic() - t0
                ok = rc == 0 and has_results(run_dir, self.metric)
                error = None
                if rc == 0 and not ok:
                    error = (f"exited 0 but wrote no readable {EVAL_FILE}"
                             + (f" and logged no {self.metric} in {METRICS_FILE}" if self.metric else ""))
                elif rc != 0:
                    error = (f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}")
                    if self._stop.is_set():
                        error = "interrupted"
                status.update(state="done" if ok else "failed", returncode=rc, ended=_now(),
                              seconds=round(secs, 1), error=error)
                status["history"].append({
                    "attempt": status["attempts"], "started": status["started"], "ended": status["ended"],
                    "returncode": rc, "resumed": resume, "seconds": round(secs, 1), "host": status["host"],
                })
                _write_json(status_path, status)
                if ok:
                    self._say(f"[done ] {run.id}  {secs:.1f} s  {self._setting(run)}")
                    outcome = Outcome(run, "done", status["attempts"], rc, time.monotonic() - t_start)
                    break
                more = attempt < self.retries and not self._stop.is_set()
                self._say(f"[fail ] {run.id}  {error}  (log: {run_dir / LOG_FILE})"
                          + ("  retrying with train.resume=last" if more else ""))
                outcome = Outcome(run, "interrupted" if self._stop.is_set() else "failed", status["attempts"], rc,
                                  time.monotonic() - t_start, error, log_tail(run_dir))
            if outcome is None:  # stopped before the first attempt
                outcome = Outcome(run, "interrupted", int(status.get("attempts", 0)), error="not started")
            return outcome
        except Exception as e:  # one broken run never stops the rest
            err = f"{type(e).__name__}: {e}"
            try:
                status.update(state="failed", ended=_now(), error=err)
                _write_json(status_path, status)
            except Exception:  # pragma: no cover - status is best effort here
                pass
            self._say(f"[fail ] {run.id}  {err}")
            return Outcome(run, "failed", int(status.get("attempts", 0)), None, time.monotonic() - t_start,
                           err, log_tail(run_dir))
        finally:
            lock.release()

    def _worker(self, k: int, queue: Queue) -> None:
        while not self._stop.is_set():
            try:
                run = queue.get_nowait()
            except Empty:
                return
            res = self._execute(run, k)
            with self._lock:
                self.results.append(res)

    def stop(self) -> None:
        """Stop launching and end every running subprocess (its whole process group)."""
        self._stop.set()
        with self._lock:
            procs = list(self._procs.values())
        for p in procs:
            _signal_group(p, signal.SIGTERM)
        deadline = time.monotonic() + 15
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                _signal_group(p, signal.SIGKILL)

    def run(self, todo: Sequence[Run]) -> list[Outcome]:
        queue: Queue = Queue()
        for r in todo:
            queue.put(r)
        threads = [
            threading.Thread(target=self._worker, args=(k, queue), name=f"sweep-worker-{k}", daemon=True)
            for k in range(min(self.workers, max(1, len(todo))))
        ]
        for t in threads:
            t.start()
        try:
            while any(t.is_alive() for t in threads):
                for t in threads:
                    t.join(timeout=0.2)
        except KeyboardInterrupt:
            self._say("interrupted: stopping the running runs (run the same command again to resume them)")
            self.stop()
            for t in threads:
                t.join(timeout=30)
            raise
        return list(self.results)


def _naming(run: Run) -> dict:
    """The row, name and replicate of a run, for status.json."""
    out = {"row": run.row, "name": run.name or run.row} if run.row else {}
    if run.replicate is not None:
        out["replicate"] = run.replicate
    return out


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def _console():
    from rich.console import Console  # lazy: rich is slow to import; only a sweep run prints tables

    return Console(highlight=False, width=None if sys.stdout.isatty() else 160)


# ------------------------------------------------------------------ summary
def print_summary(console, sweep: Sweep, outcomes: Sequence[Outcome], sweep_dir: Path) -> None:
    from rich.table import Table  # lazy: rich, as in _console
    from rich.text import Text  # lazy: rich, as in _console

    order = {"done": 0, "failed": 1, "interrupted": 2, "busy": 3, "skipped": 4}
    rows = sorted(outcomes, key=lambda o: (order.get(o.state, 9), o.run.index))
    table = Table(title=f"sweep {sweep.name}: {sweep_dir}", title_justify="left")
    named = replicate_axis(sweep) is not None
    for col in ("run",) + (("name",) if named else ()) + ("setting", "state", "attempts", "time"):
        table.add_column(col)
    keys = sweep.varying or []
    for o in rows:
        setting = " ".join(f"{k}={format_value(o.run.params[k])}" for k in keys if k in o.run.params)
        label = {"skipped": "skipped (done before)", "busy": "skipped (running elsewhere)"}.get(o.state, o.state)
        style = {"done": "green", "failed": "red", "interrupted": "red", "busy": "yellow"}.get(o.state, "dim")
        table.add_row(o.run.id, *([Text(o.run.name)] if named else []), Text(setting), Text(label, style=style),
                      str(o.attempts), f"{o.seconds:.0f} s" if o.state in ("done", "failed", "interrupted") else "")
    console.print(table)
    for o in rows:
        if o.state not in ("failed", "interrupted"):
            continue
        console.print(Text(f"{o.state}: {o.run.id} ({o.error}); last lines of {sweep_dir / o.run.id / LOG_FILE}:",
                           style="bold red"))
        for line in o.tail or ["(empty log)"]:
            console.print(Text("    " + line), soft_wrap=True)
    counts = {s: sum(o.state == s for o in outcomes) for s in order}
    console.print(Text(
        f"{counts['done']} done, {counts['failed'] + counts['interrupted']} failed, "
        f"{counts['skipped']} skipped (done before), {counts['busy']} running elsewhere. "
        f"Report: mospa sweep report {sweep_dir}"
    ))


# ------------------------------------------------------------------ entry points
def write_manifest(sweep: Sweep, runs: Sequence[Run], sweep_dir: Path, seed: int) -> Path:
    """``sweep.json``: the file's content and every run of the full expansion (all shards)."""
    path = sweep_dir / MANIFEST_FILE
    axis = replicate_axis(sweep)
    _write_json(path, {
        "name": sweep.name, "file": str(sweep.path) if sweep.path else None, "method": sweep.method,
        "seed": seed, "metric": sweep.metric, "varying": sweep.varying, "config": sweep.config,
        "replicates": axis, "replicates_flag": sweep.replicates_flag,
        "runs": [r.to_json() for r in runs],
    })
    return path


def _parse_gpus(gpus: str | Sequence[Any] | None) -> list[str]:
    if gpus is None:
        return []
    items = gpus.split(",") if isinstance(gpus, str) else [str(g) for g in gpus]
    items = [g.strip() for g in items if str(g).strip()]
    if not items:
        raise SweepError("--gpus needs at least one GPU id, e.g. --gpus 0,1")
    return items


def sweep_run_command(
    file: str | os.PathLike, workers: int | None = None, gpus: str | Sequence[Any] | None = None,
    shard: str | None = None, dry_run: bool = False, out: str | os.PathLike | None = None,
    retries: int | None = None, seed: int | None = 0, overrides: Sequence[str] = (),
    cwd: str | os.PathLike | None = None, any_program: bool = False, replicates: int | None = None,
) -> int:
    """``mospa sweep run``; returns the exit code (0 all done, 1 a run failed, 2 a usage error,
    130 interrupted). ``workers`` defaults to one per GPU given, else 1. ``replicates``
    (``--replicates N``): every row of the sweep N times, over the seeds 0 .. N-1 of its
    replicate axis (``run.seed`` unless the file's ``replicates:`` names another).

    The file's command must run mospa (a shared sweep file must not run other programs);
    ``any_program=True``, which the command line never passes, lifts that for Python callers
    that wrote the file themselves (tests with a stand-in program)."""
    console = _console()
    try:
        sweep = with_replicates(load(file, any_program=any_program), replicates)
        seed = 0 if seed is None else int(seed)
        runs = expand(sweep, seed=seed)
        mine = take_shard(runs, parse_shard(shard) if shard else None)
        gpu_list = _parse_gpus(gpus)
        n_workers = int(workers) if workers is not None else max(1, len(gpu_list))
        if n_workers < 1:
            raise SweepError("--workers must be at least 1")
        n_retries = DEFAULT_RETRIES if retries is None else int(retries)
        if n_retries < 0:
            raise SweepError("--retries must be 0 or more")
        for tok in overrides:
            if "=" not in tok:
                raise SweepError(f"extra override '{tok}' is not of the form key=value")
        sweep_dir = (Path(out or DEFAULT_OUT) / sweep.name).resolve()
        for r in mine[:1]:  # check the command template once, before anything runs
            build_command(sweep, run_args(sweep, r, sweep_dir / r.id, overrides), sweep_dir / r.id)
    except SweepError as e:
        print(f"mospa: error: {e}", file=sys.stderr)
        return 2

    shard_note = f", shard {shard}: {len(mine)} of them" if shard else ""
    axis = replicate_axis(sweep)
    if axis:
        n_rows = len({r.row for r in runs})
        seeds = sorted({format_value(r.replicate) for r in runs}, key=lambda v: (len(v), v))
        shard_note += (f"; {n_rows} row(s) x {len(seeds)} replicate(s) over {axis} ({', '.join(seeds)})"
                       + (f" from --replicates {sweep.replicates_flag}" if sweep.replicates_flag else ""))
    if sweep.config.get("early_terminate"):
        console.print("note: early_terminate needs wandb's controller; offline, every run goes to the end",
                      markup=False)
    if dry_run:
        console.print(f"sweep {sweep.name} ({sweep.method}): {len(runs)} runs{shard_note}; folder {sweep_dir}",
                      markup=False, highlight=False)
        for r in mine:
            st = read_json(sweep_dir / r.id / STATUS_FILE)
            state = "done" if is_done(sweep_dir / r.id, metric_name(sweep)) else (st.get("state", "pending") if isinstance(st, dict) else "pending")
            name = f"{r.name}  " if axis else ""
            console.print(f"{r.id}  {state:<8} {name}{' '.join(r.overrides)}", markup=False, highlight=False,
                          soft_wrap=True)
        return 0

    sweep_dir.mkdir(parents=True, exist_ok=True)
    write_manifest(sweep, runs, sweep_dir, seed)
    runner = SweepRunner(sweep, mine, sweep_dir, workers=n_workers, gpus=gpu_list, retries=n_retries,
                         extra=overrides, cwd=Path(cwd) if cwd else None, console=console)
    skipped = [r for r in mine if is_done(sweep_dir / r.id, metric_name(sweep))]
    todo = [r for r in mine if r not in skipped]
    for r in todo:
        if not (sweep_dir / r.id / STATUS_FILE).exists():
            (sweep_dir / r.id).mkdir(parents=True, exist_ok=True)
            _write_json(sweep_dir / r.id / STATUS_FILE, {
                "id": r.id, "sweep": sweep.name, "state": "pending", "attempts": 0, "history": [],
                "params": r.params, "overrides": r.overrides, **_naming(r),
            })
    console.print(
        f"sweep {sweep.name} ({sweep.method}): {len(runs)} runs{shard_note}; {len(skipped)} done before, "
        f"{len(todo)} to run with {n_workers} worker(s)"
        + (f" on GPUs {','.join(gpu_list)}" if gpu_list else "") + f"; wandb {wandb_mode()}; folder {sweep_dir}",
        markup=False, highlight=False,
    )

    old_term = None
    if threading.current_thread() is threading.main_thread():
        def _term(signum, frame):  # docker stop, kill: stop the runs like Ctrl-C does
            raise KeyboardInterrupt

        old_term = signal.signal(signal.SIGTERM, _term)
    interrupted = False
    outcomes: list[Outcome] = [Outcome(r, "skipped", int((read_json(sweep_dir / r.id / STATUS_FILE) or {}).get("attempts", 0)))
                               for r in skipped]
    try:
        outcomes += runner.run(todo)
    except KeyboardInterrupt:
        interrupted = True
        with runner._lock:
            outcomes += runner.results
        done_ids = {o.run.id for o in outcomes}
        for r in todo:
            # A run whose worker had not written its end when the threads were left behind
            # (seen once under load: status.json still "running") is marked interrupted here.
            status_path = sweep_dir / r.id / STATUS_FILE
            st = read_json(status_path) or {}
            if st.get("state") == "running":
                st.update(state="failed", error="interrupted", ended=_now())
                _write_json(status_path, st)
            if r.id not in done_ids:
                outcomes.append(Outcome(r, "interrupted", error="interrupted", tail=log_tail(sweep_dir / r.id)))
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    print_summary(console, sweep, outcomes, sweep_dir)
    if interrupted:
        return 130
    return 1 if any(o.state in ("failed", "interrupted") for o in outcomes) else 0
