"""Test isolation: every cache a library writes goes into the test's own tmp folder."""

from __future__ import annotations

import os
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
    yield


def pytest_configure(config):
    # Libraries imported at collection time (before any fixture) read these once: point them
    # at a throw-away folder too.
    home = tempfile.mkdtemp(prefix="mospa-test-home-")
    for var in _CACHE_VARS:
        os.makedirs(os.path.join(home, var.lower()), exist_ok=True)
        os.environ[var] = os.path.join(home, var.lower())
    os.environ["MPLBACKEND"] = "Agg"
    os.environ["WANDB_MODE"] = "offline"
