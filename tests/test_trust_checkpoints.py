"""Checkpoints are data, never code (issue 21): every reader loads them with weights_only=True,
a config read from one never points mospa at a file, a checkpoint of today's and of an older
mospa still sample, one process owns a run folder, and a resume says what it continues."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from mospa.cli import main
from mospa.config import compose
from mospa.runs import (
    LOCK_FILE, CheckpointError, claim_run_dir, lock_run_dir, read_checkpoint, resume_checkpoint, upgrade_checkpoint,
)
from test_bad_input import _refused, tiny_ckpt, wavs  # noqa: F401  (fixtures)
from test_training import TINY, sam  # noqa: F401  (fixture)


class _RunsCode:
    """Unpickled, it creates the marker file: proof that a reader ran the file's code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def _evil_ckpt(path, marker, base: dict | None = None):
    """A checkpoint that looks like mospa's but runs a shell command when fully unpickled."""
    ck = dict(base or {"state_dict": {}, "hyper_parameters": {"cfg": {}, "audio_dim": 1}})
    ck["payload"] = _RunsCode(marker)
    torch.save(ck, path)
    return path


@pytest.fixture
def marker(tmp_path):
    m = tmp_path / "MARKER"
    yield m
    assert not m.exists(), "a file's code ran"


@pytest.fixture(scope="module")
def trained(sam, tmp_path_factory):  # noqa: F811
    """A checkpoint written by ``mospa train`` on this version (one epoch of the tiny recipe)."""
    run = tmp_path_factory.mktemp("trained") / "run"
    rc = main(["train", *TINY, f"data.root={sam}", f"run.dir={run}", "trainer.max_epochs=1",
               "train.sample_every_n_epochs=0"])
    assert rc == 0
    return run


def _sample_argv(ckpt, wavs, out, *extra):  # noqa: F811
    left, right, _ = wavs
    return ["sample", "--ckpt", ckpt, "--left", left, "--right", right, "--out", out, "--steps", "1",
            "--source", "0,0,1", *extra]


# ---------------------------------------------------------------- every reader refuses a malicious pickle
def test_read_checkpoint_refuses_code_without_running_it(tmp_path, marker):
    evil = _evil_ckpt(tmp_path / "evil.ckpt", marker)
    with pytest.raises(CheckpointError, match="posix.system|os.system") as e:
        read_checkpoint(evil)
    assert "do not use this file" in str(e.value) and "upgrade" not in str(e.value)


@pytest.mark.parametrize("command", ["sample", "eval", "live"])
def test_commands_refuse_a_malicious_checkpoint(capsys, tmp_path, wavs, marker, command):  # noqa: F811
    evil = _evil_ckpt(tmp_path / "evil.ckpt", marker)
    left, right, stereo = wavs
    argv = {
        "sample": _sample_argv(evil, wavs, tmp_path / "o.npz"),
        "eval": ["eval", "--ckpt", evil, "--out", tmp_path / "ev"],
        "live": ["live", "--ckpt", evil, "--stereo", stereo, "--source-world", "0,0,2", "--no-view", "--fast"],
    }[command]
    _refused(capsys, argv, str(evil), "refused it unopened")


def test_train_resume_refuses_a_malicious_checkpoint_before_any_work(capsys, tmp_path, marker):
    evil = _evil_ckpt(tmp_path / "evil.ckpt", marker)
    nodata = tmp_path / "no-such-data"  # data work would fail on this; the checkpoint must be named first
    _refused(capsys, ["train", *TINY, f"data.root={nodata}", f"run.dir={tmp_path / 'r'}", f"train.resume={evil}"],
             str(evil), "refused it unopened")
    assert not (tmp_path / "r").exists()


def test_train_resume_last_refuses_a_malicious_last_ckpt(capsys, tmp_path, marker):
    run = tmp_path / "r"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("{}\n")
    _evil_ckpt(run / "checkpoints" / "last.ckpt", marker)
    _refused(capsys, ["train", *TINY, f"data.root={tmp_path / 'none'}", f"run.dir={run}", "train.resume=last"],
             "last.ckpt", "refused it unopened")


def test_train_evaluator_resume_refuses_a_malicious_checkpoint(capsys, tmp_path, marker):
    evil = _evil_ckpt(tmp_path / "evil.ckpt", marker)
    _refused(capsys, ["train-evaluator", "evaluator=demo", f"data.root={tmp_path / 'none'}",
                      f"run.dir={tmp_path / 'e'}", f"train.resume={evil}"], str(evil), "refused it unopened")


def test_upgrade_refuses_a_malicious_file_even_behind_an_old_class(tmp_path, marker):
    """A file that first asks for an OmegaConf class (so the safe load offers the upgrade) and
    then for os.system: the upgrade's own unpickler refuses it too."""
    path = tmp_path / "sneaky.ckpt"
    torch.save({"hyper_parameters": {"cfg": OmegaConf.create({"a": 1})}, "z": _RunsCode(marker)}, path)
    with pytest.raises(CheckpointError, match="upgrade"):
        read_checkpoint(path)
    with pytest.raises(CheckpointError, match="system"):
        upgrade_checkpoint(path, tmp_path / "out.ckpt")
    assert not (tmp_path / "out.ckpt").exists()


# ---------------------------------------------------------------- a config from a checkpoint names no file
def test_body_model_named_by_a_checkpoint_is_never_opened(capsys, tmp_path, wavs, tiny_ckpt, marker):  # noqa: F811
    """The checkpoint passes a weights-only load, but its config points body.smplx_model at a
    pickle that runs code: sampling uses the built-in skeleton and says so."""
    evil_pkl = tmp_path / "evil.pkl"
    import pickle

    evil_pkl.write_bytes(pickle.dumps(_RunsCode(marker)))
    ck = torch.load(tiny_ckpt, weights_only=True)
    ck["hyper_parameters"]["cfg"]["body"]["smplx_model"] = str(evil_pkl)
    path = tmp_path / "points-at-pickle.ckpt"
    torch.save(ck, path)
    out = tmp_path / "o.npz"
    assert main([str(a) for a in _sample_argv(path, wavs, out)]) == 0
    printed = capsys.readouterr().out
    assert "never opens a file a checkpoint names" in printed and str(evil_pkl) in printed
    assert out.is_file()


# ---------------------------------------------------------------- today's and older checkpoints still sample
def test_a_checkpoint_written_by_mospa_train_loads_as_data_and_samples(tmp_path, wavs, trained):  # noqa: F811
    last = trained / "checkpoints" / "last.ckpt"
    torch.load(last, map_location="cpu", weights_only=True)  # plain data: no allowlist needed
    out = tmp_path / "o.npz"
    assert main([str(a) for a in _sample_argv(last, wavs, out)]) == 0
    with np.load(out) as z:
        assert z["poses"].shape[-2:] == (55, 3) and np.isfinite(z["poses"]).all()


def test_a_checkpoint_of_todays_format_before_this_change_samples(tmp_path, wavs, tiny_ckpt):  # noqa: F811
    """tiny_ckpt is written as mospa wrote checkpoints before this change (plain config dict)."""
    out = tmp_path / "o.npz"
    assert main([str(a) for a in _sample_argv(tiny_ckpt, wavs, out)]) == 0 and out.is_file()


def test_an_older_checkpoint_with_omegaconf_objects_is_refused_then_upgraded(capsys, tmp_path, wavs, tiny_ckpt):  # noqa: F811
    """Configs as OmegaConf objects and hparams as Lightning's AttributeDict (what an older
    mospa could have pickled): refused by the safe load with the upgrade command, which turns
    the file into plain data that samples exactly like the original."""
    from lightning.fabric.utilities.data import AttributeDict

    ck = torch.load(tiny_ckpt, weights_only=True)
    ck["hyper_parameters"] = AttributeDict(cfg=OmegaConf.create(ck["hyper_parameters"]["cfg"]),
                                           audio_dim=np.int64(ck["hyper_parameters"]["audio_dim"]))
    old, new = tmp_path / "old.ckpt", tmp_path / "new.ckpt"
    torch.save(ck, old)
    _refused(capsys, _sample_argv(old, wavs, tmp_path / "a.npz"), str(old), f"mospa ckpt upgrade {old}")
    assert main(["ckpt", "upgrade", str(old), str(new)]) == 0
    up = torch.load(new, weights_only=True)
    assert type(up["hyper_parameters"]) is dict and type(up["hyper_parameters"]["cfg"]) is dict
    assert up["hyper_parameters"]["cfg"] == OmegaConf.to_container(ck["hyper_parameters"]["cfg"])
    assert main([str(a) for a in _sample_argv(new, wavs, tmp_path / "new.npz")]) == 0
    assert main([str(a) for a in _sample_argv(tiny_ckpt, wavs, tmp_path / "ref.npz")]) == 0
    with np.load(tmp_path / "new.npz") as a, np.load(tmp_path / "ref.npz") as b:
        np.testing.assert_array_equal(a["poses"], b["poses"])


# ---------------------------------------------------------------- one process per run folder
def test_a_run_folder_held_by_a_running_process_is_refused(capsys, tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        import json
        import socket

        (run / LOCK_FILE).write_text(json.dumps({"pid": holder.pid, "host": socket.gethostname(),
                                                 "command": "train", "since": "now"}))
        _refused(capsys, ["train", *TINY, f"data.root={tmp_path / 'none'}", f"run.dir={run}"],
                 str(run), f"pid {holder.pid}")
        assert (run / LOCK_FILE).exists()  # still the holder's
    finally:
        holder.kill()
        holder.wait()


def test_a_stale_lock_is_taken_over_and_released(capsys, tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    import json
    import socket

    (run / LOCK_FILE).write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "command": "train",
                                             "since": "then"}))
    lock = lock_run_dir(run)
    assert f"taking over the lock of mospa process {dead.pid}" in capsys.readouterr().out
    assert json.loads((run / LOCK_FILE).read_text())["pid"] == os.getpid()
    lock.release()
    assert not (run / LOCK_FILE).exists() and run.is_dir()  # the folder was there before: kept


def test_a_refused_run_leaves_no_folder_and_no_lock(capsys, tmp_path):
    run = tmp_path / "fresh"
    _refused(capsys, ["train", *TINY, f"data.root={tmp_path / 'none'}", f"run.dir={run}"], "none", one_line=False)
    assert not run.exists()


def test_two_locks_on_one_folder_in_one_process_tree(tmp_path):
    run = tmp_path / "r"
    first = lock_run_dir(run)
    child = subprocess.run(
        [sys.executable, "-c", f"from mospa.runs import lock_run_dir; lock_run_dir(__import__('pathlib').Path({str(run)!r}))"],
        capture_output=True, text=True)
    assert child.returncode != 0 and "is in use by another mospa process" in child.stderr
    first.release()
    assert not run.exists()  # made by the lock, nothing written: gone


# ---------------------------------------------------------------- folders that never trained, resumes
def test_a_run_folder_that_never_saved_a_checkpoint_does_not_block_a_rerun(capsys, tmp_path):
    run = tmp_path / "r"
    run.mkdir()
    (run / "config.yaml").write_text("{}\n")
    (run / "metrics.csv").write_text("step\n")
    cfg = compose([*TINY, f"run.dir={run}"])
    assert claim_run_dir(cfg, run) is True
    assert "never saved a checkpoint" in capsys.readouterr().out
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.ckpt").write_bytes(b"x")
    with pytest.raises(ValueError, match="already holds a run"):
        claim_run_dir(cfg, run)


def test_resume_says_where_it_continues_or_why_it_starts_fresh(capsys, tmp_path, trained):
    cfg = compose([*TINY, f"run.dir={tmp_path / 'empty'}", "train.resume=last"])
    assert resume_checkpoint(cfg, tmp_path / "empty") == (None, None)
    assert "starting fresh" in capsys.readouterr().out
    cfg = compose([*TINY, f"run.dir={trained}", "train.resume=last"])
    path, ck = resume_checkpoint(cfg, trained)
    said = capsys.readouterr().out
    assert path.endswith("last.ckpt") and f"step {ck['global_step']}" in said and ck["global_step"] > 0


def test_a_truncated_last_ckpt_is_refused_before_data_with_another_checkpoint_as_advice(capsys, tmp_path, trained):
    run = tmp_path / "r"
    (run / "checkpoints").mkdir(parents=True)
    good = sorted((trained / "checkpoints").glob("best-*.ckpt"))[0]
    data = (trained / "checkpoints" / "last.ckpt").read_bytes()
    (run / "checkpoints" / "last.ckpt").write_bytes(data[: len(data) // 2])
    (run / "checkpoints" / good.name).write_bytes(good.read_bytes())
    assert not zipfile.is_zipfile(run / "checkpoints" / "last.ckpt")
    line = _refused(capsys, ["train", *TINY, f"data.root={tmp_path / 'none'}", f"run.dir={run}", "train.resume=last"],
                    "last.ckpt", "truncated", good.name)
    assert "e.g. checkpoints/last.ckpt" not in line


def test_train_evaluator_refuses_a_diffusion_checkpoint_before_features(capsys, tmp_path, trained):
    _refused(capsys, ["train-evaluator", "evaluator=demo", f"data.root={tmp_path / 'none'}",
                      f"run.dir={tmp_path / 'e'}", f"train.resume={trained / 'checkpoints' / 'last.ckpt'}"],
             "motion model", "not an evaluator")
