"""Bad input is refused before any work, with one `mospa: error:` line naming the flag or file,
and nothing is written or changed by a refused command (issue 15)."""

from __future__ import annotations

import pickle
import sys
import types

import numpy as np
import pytest
import soundfile as sf
import torch
from omegaconf import OmegaConf

from fakesam import write_fake_sam
from mospa.cli import main
from mospa.config import compose
from mospa.data.audio import AudioError, feature_dims, load_ears, load_stereo
from mospa.runs import CheckpointError, read_checkpoint
from mospa.training.run import TrainingError, train
from test_training import TINY

SR = 30720


def _refused(capsys, argv, *needles, one_line: bool = True) -> str:
    """``mospa argv`` fails with exactly one `mospa: error:` line holding every needle
    (``one_line=False``: a dataset report, which lists its problems under that line)."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc != 0, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert (len(lines) == 1 or not one_line) and lines[0].startswith("mospa: error: "), err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


def _tree(folder):
    """Every file under ``folder`` with its bytes (to show nothing changed)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def wavs(tmp_path):
    t = np.arange(SR) / SR
    y = (0.3 * np.sin(2 * np.pi * 330 * t)).astype(np.float32)
    left, right, stereo = tmp_path / "l.wav", tmp_path / "r.wav", tmp_path / "s.wav"
    sf.write(left, y, SR)
    sf.write(right, 0.5 * y, SR)
    sf.write(stereo, np.stack([y, 0.5 * y], 1), SR)
    return left, right, stereo


@pytest.fixture
def junk_ckpt(tmp_path):
    """Random bytes named .ckpt: any flag check that runs before the checkpoint loads is seen
    as the error instead of the checkpoint's."""
    path = tmp_path / "junk.ckpt"
    path.write_bytes(np.random.default_rng(0).bytes(4096))
    return path


@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    """A mospa checkpoint as load_checkpoint reads it (config + weights), without training:
    trained with diffusion.steps=8."""
    from mospa.training.module import MotionDiffusionModule

    cfg = compose([*TINY, "diffusion.steps=8"])
    module = MotionDiffusionModule(cfg, audio_dim=feature_dims(list(cfg.data.feature_parts)))
    path = tmp_path_factory.mktemp("ckpt") / "tiny.ckpt"
    torch.save({"hyper_parameters": {"cfg": OmegaConf.to_container(cfg, resolve=True),
                                     "audio_dim": module.audio_dim},
                "state_dict": module.state_dict()}, path)
    return path


def _sample(ckpt, wavs, out, *extra):
    left, right, _ = wavs
    return ["sample", "--ckpt", ckpt, "--left", left, "--right", right, "--out", out, *extra]


# ---------------------------------------------------------------- mospa sample flags
@pytest.mark.parametrize("source", ["nan,0,1", "0,inf,1", "0,0,-inf"])
def test_sample_refuses_non_finite_source_before_loading(capsys, tmp_path, wavs, junk_ckpt, source):
    out = tmp_path / "o.npz"
    _refused(capsys, _sample(junk_ckpt, wavs, out, "--source", source), "--source", "finite", source)
    assert not out.exists()


@pytest.mark.parametrize("guidance", ["nan", "inf", "-0.5"])
def test_sample_refuses_bad_guidance_before_loading(capsys, tmp_path, wavs, junk_ckpt, guidance):
    out = tmp_path / "o.npz"
    _refused(capsys, _sample(junk_ckpt, wavs, out, "--source", "0,0,1", "--guidance", guidance),
             "--guidance", ">= 0")
    assert not out.exists()


@pytest.mark.parametrize("steps", ["0", "-3"])
def test_sample_refuses_steps_below_one_before_loading(capsys, tmp_path, wavs, junk_ckpt, steps):
    out = tmp_path / "o.npz"
    _refused(capsys, _sample(junk_ckpt, wavs, out, "--source", "0,0,1", "--steps", steps), "--steps", ">= 1")
    assert not out.exists()


def test_sample_refuses_more_steps_than_trained(capsys, tmp_path, wavs, tiny_ckpt, monkeypatch):
    import mospa.data.audio as audio

    def no_audio(*a, **k):  # the step count is judged before any audio is read
        raise AssertionError("audio was loaded before --steps was checked")

    monkeypatch.setattr(audio, "load_ears", no_audio)
    out = tmp_path / "o.npz"
    _refused(capsys, _sample(tiny_ckpt, wavs, out, "--source", "0,0,1", "--steps", "2000"),
             "--steps 2000", "diffusion.steps=8", "1..8")
    assert not out.exists()


def test_sample_within_trained_steps_runs(capsys, tmp_path, wavs, tiny_ckpt):
    out = tmp_path / "o.npz"
    assert main([str(a) for a in _sample(tiny_ckpt, wavs, out, "--source", "0,0,1", "--steps", "8")]) == 0
    assert np.isfinite(np.load(out)["motion"]).all()


def test_sample_refuses_out_that_is_a_folder_or_unwritable(capsys, tmp_path, wavs, junk_ckpt):
    folder = tmp_path / "already"
    folder.mkdir()
    _refused(capsys, _sample(junk_ckpt, wavs, folder, "--source", "0,0,1"), "--out", str(folder), "folder")
    assert list(folder.iterdir()) == []
    blocker = tmp_path / "plain.txt"
    blocker.write_text("a file, not a folder")
    _refused(capsys, _sample(junk_ckpt, wavs, blocker / "o.npz", "--source", "0,0,1"), "--out", "plain.txt")
    assert blocker.read_text() == "a file, not a folder"


def test_sample_names_missing_inputs_before_loading(capsys, tmp_path, wavs, junk_ckpt):
    left, right, stereo = wavs
    out = tmp_path / "o.npz"
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--left", tmp_path / "nope.wav", "--right", right,
                      "--source", "0,0,1", "--out", out], "--left", "nope.wav")
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--stereo", stereo, "--source", "0,0,1",
                      "--source-file", tmp_path / "ssl.npy", "--out", out], "--source")
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--stereo", stereo, "--source", "0,0,1", "--genre", "happy",
                      "--out", out], "happy")


# ---------------------------------------------------------------- other commands' flags
def test_other_commands_check_their_flags(capsys, tmp_path, wavs):
    left, right, _ = wavs
    _refused(capsys, ["data", "synth", "--out", tmp_path / "d", "--sequences", "0"], "--sequences", ">= 1")
    _refused(capsys, ["data", "synth", "--out", tmp_path / "d", "--workers", "0"], "--workers", ">= 1")
    assert not (tmp_path / "d").exists()
    _refused(capsys, ["eval", "--ckpt", tmp_path / "x.ckpt", "--repeats", "0", "--out", tmp_path / "e"], "--repeats")
    folder = tmp_path / "feats"
    folder.mkdir()
    _refused(capsys, ["data", "features", "--left", left, "--right", right, "--out", folder], "--out", "folder")
    assert list(folder.iterdir()) == []


# ---------------------------------------------------------------- checkpoints
def _foreign_class_ckpt(path):
    """A checkpoint that pickles an object of a mospa class this version does not have."""
    mod = types.ModuleType("mospa._gone_in_this_version")

    class OldThing:
        pass

    OldThing.__module__ = mod.__name__
    OldThing.__qualname__ = "OldThing"
    mod.OldThing = OldThing
    sys.modules[mod.__name__] = mod
    try:
        torch.save({"hyper_parameters": {"cfg": {}, "audio_dim": 1}, "state_dict": {}, "thing": OldThing()}, path)
    finally:
        del sys.modules[mod.__name__]


@pytest.mark.parametrize("kind, expect", [
    ("empty", "empty"), ("truncated", "truncated"), ("random", "not a checkpoint"), ("pickle", "cannot be read"),
    ("foreign", "another mospa version"), ("newer", "newer mospa"), ("folder", "folder"),
])
def test_bad_checkpoint_is_named_without_traceback(capsys, tmp_path, wavs, tiny_ckpt, kind, expect):
    bad = tmp_path / "bad.ckpt"
    if kind == "empty":
        bad.write_bytes(b"")
    elif kind == "truncated":
        data = tiny_ckpt.read_bytes()
        bad.write_bytes(data[: len(data) // 2])
    elif kind == "random":
        bad.write_bytes(np.random.default_rng(1).bytes(1000))
    elif kind == "pickle":
        bad.write_bytes(pickle.dumps({"a": 1}, protocol=2)[:-3])
    elif kind == "foreign":
        _foreign_class_ckpt(bad)
    elif kind == "newer":
        ck = torch.load(tiny_ckpt, weights_only=False)
        ck["mospa"] = {"format": 99, "version": "9.0"}
        torch.save(ck, bad)
    elif kind == "folder":
        bad.mkdir()
    out = tmp_path / "o.npz"
    _refused(capsys, _sample(bad, wavs, out, "--source", "0,0,1"), str(bad), expect)
    assert not out.exists()
    with pytest.raises(CheckpointError, match=expect):
        read_checkpoint(bad)


def test_weights_of_another_version_are_named(capsys, tmp_path, wavs, tiny_ckpt):
    ck = torch.load(tiny_ckpt, weights_only=False)
    ck["state_dict"] = {("old_" + k): v for k, v in ck["state_dict"].items()}
    bad = tmp_path / "renamed.ckpt"
    torch.save(ck, bad)
    _refused(capsys, _sample(bad, wavs, tmp_path / "o.npz", "--source", "0,0,1"), str(bad), "another mospa version")


# ---------------------------------------------------------------- audio
def _cut_wav(path, seconds: float, keep_seconds: float):
    """A wav whose header promises ``seconds`` but whose data stops after ``keep_seconds``."""
    sf.write(path, np.zeros(int(seconds * SR), np.float32), SR, subtype="PCM_16")
    data = path.read_bytes()
    path.write_bytes(data[: 44 + int(keep_seconds * SR) * 2])
    return path


def test_truncated_wav_is_refused_naming_the_file(capsys, tmp_path, wavs):
    left, right, _ = wavs
    cut = _cut_wav(tmp_path / "cut_l.wav", 10.0, 0.05)
    assert sf.info(str(cut)).frames > 0  # libsndfile alone would read it as a short clip
    with pytest.raises(AudioError, match=r"cut_l\.wav.*truncated.*10\.000 s.*0\.050 s"):
        load_ears(cut, right)
    stereo = tmp_path / "cut_s.wav"
    sf.write(stereo, np.zeros((SR, 2), np.float32), SR, subtype="PCM_16")
    stereo.write_bytes(stereo.read_bytes()[:1000])
    with pytest.raises(AudioError, match="cut_s.wav.*truncated"):
        load_stereo(stereo)
    out = tmp_path / "f.npy"
    _refused(capsys, ["data", "features", "--left", cut, "--right", right, "--out", out], "cut_l.wav", "truncated")
    assert not out.exists()


# ---------------------------------------------------------------- run folders
@pytest.fixture(scope="module")
def sam(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=4, n_val=2, n_test=2, seconds=8.5, sr=16000)
    return root


def _used_run(folder):
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "checkpoints" / "last.ckpt").write_bytes(b"the old run's weights")
    (folder / "config.yaml").write_text("old: config\n")
    (folder / "wandb_id.txt").write_text("oldid123")
    (folder / "notes.txt").write_text("mine")
    return _tree(folder)


def test_used_run_dir_is_refused_and_left_as_it_was(capsys, sam, tmp_path):
    run = tmp_path / "run"
    before = _used_run(run)
    line = _refused(capsys, ["train", *TINY, f"data.root={sam}", f"run.dir={run}"],
                    str(run), "train.resume=last", "new run.dir", "run.overwrite=true")
    assert "config.yaml" in line
    assert _tree(run) == before


def test_overwrite_clears_the_used_folder_first(sam, tmp_path):
    run = tmp_path / "run"
    _used_run(run)
    train(compose([*TINY, f"data.root={sam}", f"run.dir={run}", "trainer.max_epochs=1", "run.overwrite=true",
                   "logger.wandb.enabled=false"]))
    assert not (run / "notes.txt").exists() and not (run / "wandb_id.txt").exists()
    assert sorted(p.name for p in (run / "checkpoints").glob("last*.ckpt")) == ["last.ckpt"]
    ck = read_checkpoint(run / "checkpoints" / "last.ckpt")
    assert ck["hyper_parameters"]["cfg"]["model"]["latent_dim"] == 32
    assert ck["mospa"]["format"] >= 1  # stamped with the mospa that wrote it
    assert "old: config" not in (run / "config.yaml").read_text()


def test_train_refused_for_bad_data_leaves_no_run_folder(capsys, tmp_path):
    data = tmp_path / "not_sam"
    data.mkdir()
    run = tmp_path / "run"
    _refused(capsys, ["train", *TINY, f"data.root={data}", f"run.dir={run}"], str(data), one_line=False)
    assert not run.exists()


def test_resume_from_a_bad_checkpoint_is_named(sam, tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(b"PK\x03\x04 not really")
    with pytest.raises((TrainingError, CheckpointError), match="bad.ckpt.*truncated"):
        train(compose([*TINY, f"data.root={sam}", f"run.dir={tmp_path / 'run'}", f"train.resume={bad}"]))
    assert not (tmp_path / "run").exists()
