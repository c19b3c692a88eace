"""Run machinery shared by both trainers (``mospa train`` and ``mospa train-evaluator``).

One public home, below the trainers and the LightningModules, for what every run needs:

- the run folder: :func:`resolve_run_dir` (decided once, by the launching process, and handed to
  every DDP process through ``MOSPA_RUN_DIR``) and :func:`claim_run_dir`, which refuses a folder
  that already holds a run unless ``train.resume`` continues it or ``run.overwrite=true`` clears
  it first;
- checkpoints: :func:`read_checkpoint` (a missing, empty, truncated, foreign or newer file is one
  clear error naming it), :class:`CheckpointStamp` (what mospa version wrote a checkpoint),
  :func:`find_resume_checkpoint`, and the random states that make a resume exact
  (:func:`save_rng_state`, :func:`restore_rng_state`);
- loggers (CSV that survives a resume, wandb offline) and :func:`finish_wandb`, called in a
  ``finally`` so one crashed run does not poison the next of a sweep;
- trainer arguments (``trainer.*`` as they are), the one-line-per-epoch progress callback,
  :func:`is_child_process` and :func:`git_commit`.

Nothing here imports the rest of mospa beyond :mod:`mospa.utils`.
"""

from __future__ import annotations

import csv
import datetime as _dt
import importlib
import json
import os
import pickle
import random
import re
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import types
import zipfile
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import Container, DictConfig, OmegaConf

RUN_DIR_ENV = "MOSPA_RUN_DIR"
# What a run writes into its folder: any of these means the folder holds a run.
RUN_MARKERS = ("config.yaml", "run.json", "metrics.csv", "wandb_id.txt", "checkpoints", "wandb", "evaluator.ckpt")
# Bumped when a checkpoint written by this mospa can no longer be read by an older one.
CHECKPOINT_FORMAT = 1
# Top-level packages whose objects older mospa / Lightning versions may have pickled into a
# checkpoint (configs as OmegaConf containers, hparams as AttributeDict, numpy scalars): a
# checkpoint asking for one of these is offered ``mospa ckpt upgrade``; one asking for anything
# else (os.system, builtins.eval, ...) is refused as unsafe.
OLD_CHECKPOINT_MODULES = ("omegaconf", "lightning", "pytorch_lightning", "lightning_fabric", "numpy", "collections",
                          "pathlib", "typing", "builtins", "__builtin__")


class TrainingError(ValueError):
    """A problem with a training set-up, phrased for the user."""


class CheckpointError(ValueError):
    """A checkpoint file that cannot be used, phrased for the user (the file is named)."""


# ---------------------------------------------------------------- processes
def is_child_process() -> bool:
    """True in a DDP process other than the first (which decides the run folder and writes files)."""
    return int(os.environ.get("LOCAL_RANK", "0")) > 0 or int(os.environ.get("NODE_RANK", "0")) > 0


def git_commit() -> str:
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        sha = out.stdout.strip()
        if out.returncode == 0 and sha:
            dirty = subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=here, capture_output=True, text=True, timeout=5,
            ).stdout.strip()
            return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def mospa_version() -> str:
    try:

        return version("mospa")
    except Exception:  # pragma: no cover - not installed as a package
        return "unknown"


# ---------------------------------------------------------------- run folder
def resolve_run_dir(cfg: DictConfig, command: str = "train") -> Path:
    """``run.dir``, or the folder the launcher chose, or a new ``runs/<command>-<time>``."""
    if cfg.run.dir:
        path = Path(cfg.run.dir)
    elif os.environ.get(RUN_DIR_ENV):
        path = Path(os.environ[RUN_DIR_ENV])
    else:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        path = Path("runs") / f"{command}-{stamp}"
    path = path.resolve()
    os.environ[RUN_DIR_ENV] = str(path)  # inherited by DDP processes Lightning launches
    return path


def used_run_dir(path: Path) -> list[str]:
    """The run files already in ``path`` (empty when it holds no run)."""
    if not path.is_dir():
        return []
    return [m for m in RUN_MARKERS if (path / m).exists()]


def trained_checkpoints(path: Path) -> list[Path]:
    """The checkpoints a run in ``path`` has written (``checkpoints/*.ckpt``, ``evaluator.ckpt``)."""
    found = sorted((path / "checkpoints").glob("*.ckpt")) if (path / "checkpoints").is_dir() else []
    return found + ([path / "evaluator.ckpt"] if (path / "evaluator.ckpt").is_file() else [])


def claim_run_dir(cfg: DictConfig, run_dir: Path) -> bool:
    """Refuse a folder that already holds a run, unless this run continues or replaces it.

    ``train.resume`` continues it; ``run.overwrite=true`` replaces it: returns True, and
    :func:`open_run_dir` empties the folder once everything else was checked. A folder whose run
    never wrote a checkpoint (it stopped before its first save: a bad learning rate, a crash)
    holds nothing to keep: it is replaced too, said in one line. Nothing in the folder changes
    here. Only the launching process decides (DDP processes it starts find the folder it
    claimed); :func:`lock_run_dir` makes sure no other process is using it."""
    if is_child_process():
        return False
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"run.dir={run_dir} is a file, not a folder; choose a folder for the run")
    found = used_run_dir(run_dir)
    if not found or cfg.train.resume:
        return False
    if bool(cfg.run.get("overwrite", False)):
        return True
    if not trained_checkpoints(run_dir):
        print(f"run.dir={run_dir} holds a run that never saved a checkpoint ({', '.join(found)}): starting over in it",
              flush=True)
        return True
    raise TrainingError(
        f"run.dir={run_dir} already holds a run ({', '.join(found)}); continue it with train.resume=last, "
        f"choose a new run.dir, or replace it with run.overwrite=true (deletes everything in that folder)"
    )


def open_run_dir(run_dir: Path, overwrite: bool = False) -> Path:
    """Make the run folder; with ``overwrite`` (what :func:`claim_run_dir` returned) empty it first
    (all but this process's lock file)."""
    if overwrite and run_dir.is_dir():
        for child in run_dir.iterdir():
            if child.name in (LOCK_FILE, RUN_TEMP):
                continue
            if child.is_dir() and not child.is_symlink():
                shutil.rmtree(child)
            else:
                child.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


# ---------------------------------------------------------------- one process per run folder
LOCK_FILE = ".mospa.lock"


class RunLock:
    """``run_dir/.mospa.lock``, created exclusively, holding the owner's pid, host and command.

    Taken by the launching process before anything else (two ``mospa train`` runs into one
    ``run.dir`` would write one CSV and one wandb id from two processes); a lock left by a process
    that is no longer running (killed, crashed) is taken over with one line. :meth:`release`
    removes the lock, and the folder too when this lock made it and nothing else was written (a
    run refused for bad data leaves no folder behind)."""

    def __init__(self, path: Path | None, made_folder: bool):
        self.path, self.made_folder = path, made_folder

    def release(self) -> None:
        if self.path is None:  # a DDP child's: its launcher holds the lock
            return
        try:
            owner = _read_lock(self.path)
            if owner.get("pid") == os.getpid():
                self.path.unlink(missing_ok=True)
            if self.made_folder and self.path.parent.is_dir() and not any(self.path.parent.iterdir()):
                self.path.parent.rmdir()
        except OSError:  # pragma: no cover - best effort: never mask the run's own error
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


def _read_lock(path: Path) -> dict:

    try:
        data = json.loads(path.read_text())
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    except OSError:  # pragma: no cover
        return False
    return True


def lock_run_dir(run_dir: Path, command: str = "train") -> RunLock:
    """Take the run folder's lock for this process (a no-op lock in a DDP child, which shares its
    launcher's). Refuses a folder another running process holds. Use as ``with lock_run_dir(...):``."""

    if is_child_process():
        return RunLock(None, False)
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"run.dir={run_dir} is a file, not a folder; choose a folder for the run")
    made = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_FILE
    me = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
          "since": _dt.datetime.now().isoformat(timespec="seconds")}
    for _ in range(3):
        try:
            fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            owner = _read_lock(path)
            pid, host = owner.get("pid"), owner.get("host")
            if isinstance(pid, int) and host == me["host"] and not _pid_running(pid):
                print(f"run.dir={run_dir}: taking over the lock of mospa process {pid} ({owner.get('command')}, "
                      f"since {owner.get('since')}), which is no longer running", flush=True)
                path.unlink(missing_ok=True)
                continue
            if not owner:  # being written by its owner this instant, or damaged: look again

                time.sleep(0.2)
                owner = _read_lock(path)
                if not owner:
                    path.unlink(missing_ok=True)
                    continue
            where = f"pid {pid}" + ("" if host == me["host"] else f" on {host}")
            raise TrainingError(
                f"run.dir={run_dir} is in use by another mospa process ({where}, {owner.get('command')} since "
                f"{owner.get('since')}); wait for it to finish or choose another run.dir"
                + ("" if host == me["host"] else f" (if that process is gone, delete {path})")
            )
        with os.fdopen(fd, "w") as fh:
            json.dump(me, fh)
        _clear_stale_temp(run_dir)
        return RunLock(path, made)
    raise TrainingError(f"run.dir={run_dir}: could not take its lock {path}; try again")  # pragma: no cover


# ---------------------------------------------------------------- checkpoints
def read_checkpoint(path: str | Path, *, hint: str | None = None) -> dict:
    """A checkpoint file read as data: ``torch.load(weights_only=True)`` on the CPU, so a file
    whose pickle would build any other object (and so could run code) is refused unopened.

    Every failure is one :class:`CheckpointError` naming the file: missing, a folder, empty,
    truncated, not a checkpoint, holding objects other than tensors and plain data (the refusal
    says how to convert a file you trust: ``mospa ckpt upgrade``), or from a newer mospa.
    ``hint`` replaces the default advice for a damaged file (e.g. a resume's own)."""

    import torch  # lazy: torch stays out of the light paths

    path = Path(path)
    hint = hint or "use another checkpoint or train again"
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    if path.is_dir():
        raise CheckpointError(f"checkpoint {path} is a folder, not a checkpoint file")
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes): it was never written completely; {hint}")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head.startswith(b"PK") and not zipfile.is_zipfile(path):
        raise CheckpointError(f"checkpoint {path} is truncated ({size} bytes, its archive is cut off); {hint}")
    if not head.startswith(b"PK") and not head.startswith(b"\x80"):
        raise CheckpointError(f"{path} is not a checkpoint (not a PyTorch file written by mospa train)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "weights_only" in str(e) or "Unsupported global" in str(e) or "GLOBAL" in str(e):
            asked = _unsafe_global(e)
            if asked and asked.split(".")[0] == "mospa":
                raise CheckpointError(
                    f"checkpoint {path} was written by another mospa version (it holds a {asked} object, and this "
                    f"mospa reads checkpoints as plain data only); use the mospa version that wrote it or train again"
                ) from None
            if asked and asked.split(".")[0] not in OLD_CHECKPOINT_MODULES:
                raise CheckpointError(
                    f"checkpoint {path} asks to run {asked} when opened, which no mospa checkpoint holds: "
                    f"mospa refused it unopened (loads checkpoints as data only); do not use this file"
                ) from None
            raise CheckpointError(
                f"checkpoint {path} holds objects other than tensors and plain data ({asked or _first_line(e)}); "
                f"mospa loads checkpoints as data only and never runs what a file holds. If you trust this file "
                f"(you wrote it with an older mospa), convert it once: mospa ckpt upgrade {path} NEW.ckpt"
            ) from None
        raise CheckpointError(f"checkpoint {path} cannot be read: truncated, damaged or not a checkpoint "
                              f"({_first_line(e)}); {hint}") from None
    except (EOFError, zipfile.BadZipFile) as e:
        raise CheckpointError(f"checkpoint {path} is truncated or damaged ({e}); {hint}") from None
    except Exception as e:  # noqa: BLE001 - any other failure of the safe load is a damaged file
        raise CheckpointError(
            f"checkpoint {path} cannot be read: truncated, damaged or not a checkpoint ({_first_line(e)}); {hint}"
        ) from None
    return _checked_checkpoint(ck, path)


def _first_line(e: BaseException) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def _unsafe_global(e: BaseException) -> str | None:
    """The class or function a refused pickle asked for, from torch's weights-only message."""

    m = (re.search(r"but got <class '([\w.]+)'>", str(e)) or re.search(r"GLOBAL ([\w.]+)", str(e))
         or re.search(r"Unsupported global: ([\w.]+)", str(e)))
    return m.group(1) if m else None


def _checked_checkpoint(ck: Any, path: Path) -> dict:
    if not isinstance(ck, dict):
        raise CheckpointError(f"{path} is not a mospa checkpoint (it holds a {type(ck).__name__}, not a dict)")
    stamp = ck.get("mospa") if isinstance(ck.get("mospa"), dict) else {}
    if int(stamp.get("format", 0)) > CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path} is from a newer mospa ({stamp.get('version', '?')}, checkpoint format "
            f"{stamp['format']}; this mospa {mospa_version()} reads up to {CHECKPOINT_FORMAT}); update mospa"
        )
    return ck


def upgrade_checkpoint(src: str | Path, dst: str | Path) -> Path:
    """``mospa ckpt upgrade``: rewrite an older mospa checkpoint as plain data.

    Still no open unpickle: the file is read through an unpickler that admits what torch's
    weights-only loader admits (tensors, plain data) and, besides, only the classes an older
    mospa or Lightning pickled into its checkpoints (:func:`_old_checkpoint_class`: OmegaConf
    containers and nodes, Lightning's AttributeDict, numpy arrays and scalars, OrderedDict,
    paths). Those become plain dicts, lists and scalars; a file asking for anything else (a
    function, another class) is refused unopened. The result is written atomically and read back
    with :func:`read_checkpoint` before this returns; a checkpoint that already loads as data is
    copied as it is."""

    import torch  # lazy: torch stays out of the light paths

    src, dst = Path(src), Path(dst)
    if dst.exists() and src.resolve() == dst.resolve():
        raise CheckpointError(f"mospa ckpt upgrade: write the upgraded file beside {src}, not over it")
    try:
        read_checkpoint(src)
    except CheckpointError as e:
        if "holds objects other than tensors" not in str(e):
            raise
    else:
        _copy_atomic(src, dst)
        return dst
    try:
        ck = torch.load(src, map_location="cpu", weights_only=False, pickle_module=_upgrade_pickle_module())
    except pickle.UnpicklingError as e:
        raise CheckpointError(f"mospa ckpt upgrade: {src} asks for {_unsafe_global(e) or _first_line(e)}, "
                              f"which no mospa checkpoint holds; refused unopened") from None
    except Exception as e:  # a damaged file: read_checkpoint named it above, so this is rare
        raise CheckpointError(f"mospa ckpt upgrade: {src} cannot be read ({_first_line(e)})") from None
    _save_atomic(_to_plain(_checked_checkpoint(ck, src), "checkpoint"), dst)
    read_checkpoint(dst)
    return dst


def _upgrade_pickle_module():
    """A ``pickle_module`` for ``torch.load`` whose unpickler resolves only torch's weights-only
    globals and :func:`_old_checkpoint_class` (every other global is an UnpicklingError)."""
    import _compat_pickle  # lazy: the restricted unpickler only

    import torch  # lazy: torch stays out of the light paths

    try:
        from torch._weights_only_unpickler import _get_allowed_globals  # lazy: torch stays out of the light paths

        allowed = dict(_get_allowed_globals())
    except ImportError:  # pragma: no cover - a torch without it: tensors still rebuild via torch._utils
        allowed = {}

    class Unpickler(pickle.Unpickler):
        def find_class(self, module, name):
            # torch writes protocol 2, so Python 3 names arrive in their Python 2 spelling
            # (__builtin__.long for int): map them back as pickle's own find_class does.
            if (module, name) in _compat_pickle.NAME_MAPPING:
                module, name = _compat_pickle.NAME_MAPPING[(module, name)]
            elif module in _compat_pickle.IMPORT_MAPPING:
                module = _compat_pickle.IMPORT_MAPPING[module]
            key = f"{module}.{name}"
            if key in allowed:
                return allowed[key]
            if module in ("torch._utils", "torch") and name.startswith(("_rebuild_", "Size", "device")):
                return getattr(torch._utils if module == "torch._utils" else torch, name)
            cls = _old_checkpoint_class(key)
            if cls is None:
                raise pickle.UnpicklingError(f"GLOBAL {key}")
            return cls

    def load(fh, **kw):
        return Unpickler(fh, **kw).load()

    return types.SimpleNamespace(Unpickler=Unpickler, load=load, __name__="mospa_restricted_pickle")


def _old_checkpoint_class(name: str):
    """The class ``name`` if an older mospa / Lightning checkpoint may hold it, else None.

    Classes only (a function could be called with the file's arguments): OmegaConf's containers,
    nodes and metadata, Lightning's AttributeDict, numpy's array / scalar rebuilders and dtypes,
    OrderedDict, pathlib paths and typing.Any."""

    module, _, attr = name.rpartition(".")
    module = module or "builtins"  # torch names builtins bare ("dict")
    name = f"{module}.{attr}"
    top = module.split(".")[0]
    exact = {
        "numpy.core.multiarray._reconstruct", "numpy._core.multiarray._reconstruct",
        "numpy.core.multiarray.scalar", "numpy._core.multiarray.scalar", "numpy.ndarray", "numpy.dtype",
        "collections.OrderedDict", "collections.defaultdict", "pathlib.PosixPath", "pathlib.WindowsPath", "pathlib.PurePosixPath",
        "typing.Any", *(f"builtins.{t}" for t in ("dict", "list", "tuple", "set", "int", "float", "str", "bool")),
    }
    attr_dict = attr == "AttributeDict" and top in ("lightning", "pytorch_lightning", "lightning_fabric")
    numpy_dtype = module in ("numpy.dtypes",) and attr.endswith("DType")
    if not (name in exact or attr_dict or numpy_dtype or top == "omegaconf"):
        return None
    try:
        obj = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        return None
    if top == "omegaconf" and not isinstance(obj, type):
        return None
    return obj


def _copy_atomic(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _to_plain(obj: Any, where: str) -> Any:
    """Tensors, numbers, strings and containers as they are; OmegaConf containers and numpy
    values as plain Python; anything else refused (naming where it sits)."""
    import torch  # lazy: torch stays out of the light paths

    if obj is None or isinstance(obj, (bool, int, float, str, bytes, torch.Tensor, torch.Size, torch.dtype)):
        return obj
    if isinstance(obj, Container):
        return OmegaConf.to_container(obj, resolve=True)
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        out = type(obj)() if type(obj).__module__ in ("builtins", "collections") else {}
        for k, v in obj.items():
            out[_to_plain(k, where)] = _to_plain(v, f"{where}[{k!r}]")
        return out
    if isinstance(obj, (list, tuple)):
        seq = [_to_plain(v, f"{where}[{i}]") for i, v in enumerate(obj)]
        return tuple(seq) if isinstance(obj, tuple) else seq
    if isinstance(obj, Path):
        return str(obj)
    raise CheckpointError(f"mospa ckpt upgrade: {where} holds a {type(obj).__module__}.{type(obj).__name__}, "
                          f"which mospa cannot turn into plain data")


def _save_atomic(obj: Any, dst: Path) -> None:
    import torch  # lazy: torch stays out of the light paths

    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".tmp")
    try:
        torch.save(obj, tmp)
        os.replace(tmp, dst)
    finally:
        tmp.unlink(missing_ok=True)


def checkpoint_origin(ck: dict) -> str:
    """'another mospa version (X; this is Y)', for a checkpoint whose config or weights do not fit."""
    stamp = ck.get("mospa") if isinstance(ck.get("mospa"), dict) else {}
    wrote = f"written by mospa {stamp['version']}" if stamp.get("version") else "unstamped, so older"
    return f"another mospa version ({wrote}; this is mospa {mospa_version()})"


def _checkpoint_stamp_class():
    import lightning as L  # lazy: lightning (about 1 s to import) only when a trainer is built

    class CheckpointStamp(L.Callback):
        """Records in every checkpoint which mospa wrote it (``checkpoint['mospa']``)."""

        def on_save_checkpoint(self, trainer, pl_module, checkpoint):
            checkpoint["mospa"] = {"format": CHECKPOINT_FORMAT, "version": mospa_version()}

    return CheckpointStamp


def CheckpointStamp():
    return _checkpoint_stamp_class()()


def find_resume_checkpoint(cfg: DictConfig, run_dir: Path) -> str | None:
    """The file ``train.resume`` names (``last``: ``run_dir/checkpoints/last.ckpt``), or None when
    there is nothing to resume yet (``last`` before a first save: a fresh start, so re-running a
    sweep just works)."""
    r = cfg.train.resume
    if not r:
        return None
    path = run_dir / "checkpoints" / "last.ckpt" if r == "last" else Path(r)
    if not path.is_file():
        if r == "last":
            return None
        raise TrainingError(f"train.resume={r}: checkpoint {path} does not exist")
    return str(path)


def resume_checkpoint(cfg: DictConfig, run_dir: Path) -> tuple[str | None, dict | None]:
    """:func:`find_resume_checkpoint`, read as data (:func:`read_checkpoint`) before any other
    work, and said in one line: which checkpoint and step the run continues from, or why it
    starts fresh. Returns ``(path, checkpoint)`` or ``(None, None)``."""
    path = find_resume_checkpoint(cfg, run_dir)
    if path is None:
        if cfg.train.resume:
            print(f"train.resume={cfg.train.resume}: {run_dir / 'checkpoints' / 'last.ckpt'} does not exist yet "
                  f"(the run saved no checkpoint before it stopped): starting fresh", flush=True)
        return None, None
    others = [p for p in trained_checkpoints(run_dir) if p.suffix == ".ckpt" and str(p) != str(Path(path))]
    hint = (f"resume from another of the run's checkpoints (train.resume={others[0]})" if others
            else "start the run over with run.overwrite=true, or give train.resume another checkpoint")
    ck = read_checkpoint(path, hint=hint)
    print(f"resuming from {path} (epoch {int(ck.get('epoch', 0))}, step {int(ck.get('global_step', 0))})", flush=True)
    return path, ck


def save_rng_state(checkpoint: dict) -> None:
    """Random states into a Lightning checkpoint, so a resumed run draws the same shuffles, noise
    and dropout (plain types and tensors only, so the checkpoint loads with weights_only=True)."""
    import torch  # lazy: torch stays out of the light paths

    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    checkpoint["mospa_rng"] = {
        "torch": torch.get_rng_state(),
        "numpy": [kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(gauss)],
        "python": random.getstate(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
    }


def restore_rng_state(checkpoint: dict) -> None:
    """The random states :func:`save_rng_state` put into ``checkpoint``, if any."""
    import torch  # lazy: torch stays out of the light paths

    rng = checkpoint.get("mospa_rng")
    if rng:
        torch.set_rng_state(rng["torch"])
        kind, keys, pos, has_gauss, gauss = rng["numpy"]
        np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
        random.setstate(rng["python"])
        if rng.get("cuda") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])


# ---------------------------------------------------------------- trainer, loggers, callbacks
def trainer_kwargs(cfg: DictConfig) -> dict[str, Any]:
    """``trainer.*`` for ``lightning.Trainer`` as they are (nulls left out)."""
    kw = OmegaConf.to_container(cfg.trainer, resolve=True)
    assert isinstance(kw, dict)
    # Without a terminal the bar is replaced by EpochSummary (see progress_callbacks).
    kw["enable_progress_bar"] = bool(kw.get("enable_progress_bar")) and sys.stdout.isatty()
    return {k: v for k, v in kw.items() if v is not None}


def _resumable_csv_logger(run_dir: Path, keep_until_step: int | None):
    """A CSVLogger writing ``run_dir/metrics.csv`` that, on resume, keeps the rows logged up to
    the checkpoint (Lightning's own deletes the file) and appends after them."""

    from lightning.pytorch.loggers import (  # lazy: lightning (about 1 s to import) only when a trainer is built
        CSVLogger,
    )

    class ResumableCSVLogger(CSVLogger):
        @property
        def experiment(self):
            if self._experiment is not None:
                return self._experiment
            path = Path(self.log_dir) / "metrics.csv"
            rows, header = [], []
            if keep_until_step is not None and path.is_file():
                with open(path, newline="") as fh:
                    reader = csv.DictReader(fh)
                    header = list(reader.fieldnames or [])
                    rows = [r for r in reader if r.get("step") and int(float(r["step"])) <= keep_until_step]
            exp = super().experiment
            if header and exp is not None:
                with open(path, "w", newline="") as fh:
                    writer = csv.DictWriter(fh, fieldnames=header)
                    writer.writeheader()
                    writer.writerows(rows)
                exp.metrics_keys = header
            return exp

    return ResumableCSVLogger(save_dir=str(run_dir), name="", version="")


def build_loggers(cfg: DictConfig, run_dir: Path, run_name: str, resume_step: int | None = None):
    """CSV (``run_dir/metrics.csv``) and wandb (offline by default, one id per run folder)."""
    from lightning.pytorch.loggers import (  # lazy: lightning (about 1 s to import) only when a trainer is built
        WandbLogger,
    )

    loggers = []
    if cfg.logger.csv.enabled:
        loggers.append(_resumable_csv_logger(run_dir, resume_step))
    w = cfg.logger.wandb
    if w.enabled and w.mode != "disabled":
        os.environ.setdefault("WANDB_DIR", str(run_dir))
        _import_wandb_with_temp_in(run_dir)
        id_file = run_dir / "wandb_id.txt"
        if id_file.is_file():
            run_id = id_file.read_text().strip()
        else:

            run_id = secrets.token_hex(4)
            if not is_child_process():
                id_file.write_text(run_id)
        loggers.append(
            WandbLogger(
                save_dir=str(run_dir), project=w.project, entity=w.entity, group=w.group,
                tags=list(w.tags), name=w.name or run_name, id=run_id, resume="allow", mode=w.mode,
                config=OmegaConf.to_container(cfg, resolve=True),
                # a sweep's row (mospa sweep run sets it per run): passed, not left to wandb's
                # settings, which a process reads once
                job_type=os.environ.get("WANDB_JOB_TYPE") or None,
            )
        )
    return loggers


RUN_TEMP = ".tmp"


def _import_wandb_with_temp_in(run_dir: Path) -> None:
    """wandb makes two temporary folders when first imported (media, artifacts) and removes them
    at a clean exit only: a killed run left them in the system's temp folder. Imported here the
    first time with Python's temp folder pointed at ``run_dir/.tmp``, they stay in the run
    folder, and the next run there (a resume) clears what a killed one left
    (:func:`_clear_stale_temp`)."""

    if "wandb" in sys.modules or is_child_process():
        return
    tmp = run_dir / RUN_TEMP
    tmp.mkdir(parents=True, exist_ok=True)
    before = tempfile.tempdir
    tempfile.tempdir = str(tmp)
    try:
        import wandb  # noqa: F401  # lazy: wandb (a slow import) only when a run logs to it
        import wandb.sdk.artifacts.artifact  # noqa: F401  (its folder is made at import too)  # lazy: wandb (a slow import) only when a run logs to it
    except Exception:  # pragma: no cover - wandb's own import error surfaces in WandbLogger
        pass
    finally:
        tempfile.tempdir = before


def _clear_stale_temp(run_dir: Path) -> None:
    """Remove ``run_dir/.tmp`` left by a killed run (the lock is ours, so no other process uses
    it), unless this process's own wandb keeps its folders there."""

    tmp = run_dir / RUN_TEMP
    if not tmp.is_dir():
        return
    mine = sys.modules.get("wandb.sdk.data_types._private")
    if mine is not None and str(getattr(getattr(mine, "MEDIA_TMP", None), "name", "")).startswith(str(tmp)):
        return
    shutil.rmtree(tmp, ignore_errors=True)


def finish_wandb() -> None:
    """Close the wandb run, if one is open (in a ``finally``: never masks the real error)."""
    try:
        import wandb  # lazy: wandb (a slow import) only when a run logs to it

        if wandb.run is not None:
            wandb.finish()
    except Exception:  # pragma: no cover - closing must never mask the real error
        pass


def _epoch_summary_class():
    import lightning as L  # lazy: lightning (about 1 s to import) only when a trainer is built

    class EpochSummary(L.Callback):
        """Prints one line per epoch (train and val loss) when no terminal shows a bar."""

        def on_train_epoch_end(self, trainer, pl_module):
            if not trainer.is_global_zero:
                return
            m = trainer.callback_metrics
            parts = [f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs}"]
            for key in ("train/loss_epoch", "val/loss", "val/recon_mpjpe_mm"):
                if key in m:
                    parts.append(f"{key}={float(m[key]):.4g}")
            print("  " + "  ".join(parts), flush=True)

    return EpochSummary


def EpochSummary():
    return _epoch_summary_class()()


def progress_callbacks(cfg: DictConfig) -> list:
    """A live bar on a terminal; one line per epoch in logs and CI, where a bar is noise."""
    if not cfg.trainer.enable_progress_bar:
        return []
    from lightning.pytorch.callbacks import (  # lazy: lightning (about 1 s to import) only when a trainer is built
        RichProgressBar,
    )

    return [RichProgressBar(leave=True) if sys.stdout.isatty() else EpochSummary()]


__all__ = [
    "CHECKPOINT_FORMAT", "CheckpointError", "CheckpointStamp", "EpochSummary", "RUN_DIR_ENV", "RUN_MARKERS",
    "TrainingError", "build_loggers", "checkpoint_origin", "claim_run_dir", "find_resume_checkpoint",
    "finish_wandb", "git_commit", "is_child_process", "mospa_version", "open_run_dir", "progress_callbacks",
    "read_checkpoint", "resolve_run_dir", "restore_rng_state", "save_rng_state", "trainer_kwargs", "used_run_dir",
    "LOCK_FILE", "RunLock", "lock_run_dir", "resume_checkpoint", "trained_checkpoints", "upgrade_checkpoint",
]
