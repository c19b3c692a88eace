"""Test isolation: every cache a library writes goes into the test's own tmp folder."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

import pytest

_CACHE_VARS = (
    "XDG_CACHE_HOME",
    "MPLCONFIGDIR",
    "WANDB_DIR",
    "WANDB_CACHE_DIR",
    "WANDB_CONFIG_DIR",
    "WANDB_DATA_DIR",
    "TORCHINDUCTOR_CACHE_DIR",
)


@pytest.fixture(autouse=True)
def _isolated_env(tmp_path_factory, monkeypatch):
    home = tmp_path_factory.mktemp("home")
    for var in _CACHE_VARS:
        path = home / var.lower()
        path.mkdir()
        monkeypatch.setenv(var, str(path))
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_DISABLE_GIT", "true")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # A training run names its folder in the environment for its DDP processes (mospa.runs):
    # one test's run folder must not become the next test's on the same worker.
    monkeypatch.delenv("MOSPA_RUN_DIR", raising=False)
    yield


if os.environ.get("PYTEST_XDIST_WORKER"):
    # Two workers already use the machine's two cores: one BLAS/OpenMP thread per worker (and
    # per process it starts). Read when numpy and torch load, i.e. after this conftest.
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_var, "1")


def pytest_configure(config):
    # Libraries imported at collection time (before any fixture) read these once: point them
    # at a throw-away folder too.
    home = tempfile.mkdtemp(prefix="mospa-test-home-")
    for var in _CACHE_VARS:
        os.makedirs(os.path.join(home, var.lower()), exist_ok=True)
        os.environ[var] = os.path.join(home, var.lower())
    os.environ["MPLBACKEND"] = "Agg"
    os.environ["WANDB_MODE"] = "offline"
    if not os.environ.get("PYTEST_XDIST_WORKER"):  # the controller (or the only process), before any worker
        _warm_librosa_kernels()


# ------------------------------------------------------------------ two workers (pytest-xdist)
# `make test` runs `pytest -n 2 --dist loadgroup`: a test is sent to whichever worker is free,
# except that the tests of a module sharing a module-scoped fixture (a trained checkpoint, a
# prepared dataset) go to one worker together, so the fixture is built once. The longest units
# are sent first, so no long test starts last and runs alone on one worker at the end.

# Seconds measured on a 2-core machine (pytest --durations): the scheduling order only, never
# a limit. Keys are node-id prefixes; a module's group weighs what its tests weigh together.
_KNOWN_SECONDS = {
    "tests/test_learning.py::test_overfits_eight_clips": 100,
    "tests/test_sweeps.py::test_smoke_sweep_end_to_end": 45,
    "tests/test_held_ears.py::test_worker_processes": 25,
    "tests/test_held_ears.py::test_only_the_train_split": 14,
    "tests/test_baselines.py::test_staged_baselines_train_under_ddp": 20,
    "tests/test_synth_dataset.py::test_demo_end_to_end_small": 22,
    "tests/test_synth_dataset.py::test_reactions_point_the_right_way": 12,
    "tests/test_synth_dataset.py::test_deterministic_whatever_the_workers": 9,
    "tests/test_audio_features.py::test_fast_equals_reference": 6,
    "tests/test_validation.py::test_every_repository_config_is_in_range": 2,
    "tests/test_evaluation.py::test_run_writes_the_table": 16,
    "tests/test_evaluation.py::test_reference_rows_do_not_depend": 11,
    "tests/test_evaluation.py::test_eval_uses_the_evaluators_features": 11,
    "tests/test_training.py::test_ddp_two_cpu_processes": 16,
    "tests/test_live.py::test_view_page_in_headless_chromium": 13,
    "tests/test_live.py::test_stdin_pcm": 7,
    "tests/test_live_heard.py::test_live_stdin_mono_raw_pcm": 8,
    "tests/test_metrics_ddp.py::test_metrics_two_process_ddp": 7,
    "tests/test_datamodule.py::test_the_causal_recipe": 7,
    "tests/test_datamodule.py::test_batches_shapes_and_windows": 6,
    "tests/test_media_callback.py::test_offline_wandb_run": 7,
    "tests/test_config.py::test_repository_configs_compose": 6,
    "tests/test_report.py::test_report_loads_and_plays_in_headless_chromium": 6,
    "tests/test_bailando.py::test_a_run_killed_inside_a_stage": 5,
}


def _shares_a_module_fixture(item) -> bool:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return False
    return any(defs and defs[-1].scope in ("module", "class", "package")
               for defs in info.name2fixturedefs.values())


def _seconds(item) -> float:
    return next((s for key, s in _KNOWN_SECONDS.items() if item.nodeid.startswith(key)), 0.5)


@pytest.hookimpl(trylast=True)  # after -m has deselected
def pytest_collection_modifyitems(config, items):
    # Group: one module's tests that share a module-scoped fixture stay on one worker.
    units: dict[str, list] = {}
    for item in items:
        if _shares_a_module_fixture(item) and not any(item.iter_markers("xdist_group")):
            item.add_marker(pytest.mark.xdist_group(item.nodeid.split("::")[0]))
        groups = sorted({str(m.args[0] if m.args else m.kwargs.get("name", "default"))
                         for m in item.iter_markers("xdist_group")})
        units.setdefault("_".join(groups) if groups else item.nodeid, []).append(item)
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return  # one process: the collection order, unchanged
    # Order: the longest unit first (a stable sort: ties keep the collection order; pytest-xdist
    # is run with --no-loadscope-reorder so that it keeps this order).
    weight = {key: sum(_seconds(it) for it in unit) for key, unit in units.items()}
    items[:] = [it for key in sorted(units, key=lambda k: -weight[k]) for it in units[key]]


def _warm_librosa_kernels() -> None:
    """Before the workers start: librosa's numba kernels compiled once, in one process, if their
    on-disk cache is missing (a fresh install not made by `make`, which warms it itself). Two
    workers compiling them at once can tear the cache and crash a later process
    (mospa.data.audio.warm)."""
    from mospa.utils.librosa_cache import kernels_cached

    if not kernels_cached():
        subprocess.run([sys.executable, "-m", "mospa.data.audio.warm"], check=True)
