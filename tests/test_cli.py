"""The mospa command line: overrides, config saving, clear errors."""

from __future__ import annotations

import numpy as np
import soundfile as sf

from mospa.cli import main
from mospa.data.audio import extract_features, load_ears


def _wav(path, y, sr=30720):
    sf.write(path, y, sr)
    return str(path)


def test_features_command_writes_array_and_config(tmp_path, capsys):
    sr = 30720
    t = np.arange(2 * sr) / sr
    left = _wav(tmp_path / "a_l.wav", (0.3 * np.sin(2 * np.pi * 440 * t)).astype(np.float32))
    right = _wav(tmp_path / "a_r.wav", (0.1 * np.sin(2 * np.pi * 440 * t)).astype(np.float32))
    out = tmp_path / "f.npy"
    assert main(["data", "features", "--left", left, "--right", right, "--out", str(out), "--parts", "mfcc,rms"]) == 0
    arr = np.load(out)
    ears = load_ears(left, right)
    np.testing.assert_array_equal(arr, extract_features(ears[0], ears[1], parts=["mfcc", "rms"]))
    assert arr.shape == (61, 42) and arr.dtype == np.float32
    assert (tmp_path / "f.config.yaml").is_file()
    st = _wav(tmp_path / "s.wav", np.stack([ears[0], ears[1]], 1))
    assert main(["data", "features", "--stereo", st, "--out", str(tmp_path / "g.npy"), "--parts", "mfcc,rms"]) == 0
    np.testing.assert_allclose(np.load(tmp_path / "g.npy"), arr, atol=1e-4)


def test_errors_name_the_problem(tmp_path, capsys):
    mono = _wav(tmp_path / "m.wav", np.zeros(30720, np.float32))
    assert main(["data", "features", "--stereo", mono, "--out", str(tmp_path / "x.npy")]) == 1
    assert "m.wav" in capsys.readouterr().err
    assert main(["data", "features", "--left", mono, "--out", str(tmp_path / "x.npy")]) == 2
    assert "--right" in capsys.readouterr().err
    assert main(["config", "show", "data.widow=3"]) == 2
    err = capsys.readouterr().err
    assert "data.widow" in err and "data.window" in err
    assert not (tmp_path / "x.npy").exists()


def test_config_show_applies_overrides(capsys):
    assert main(["config", "show", "experiment=paper", "optim.lr=3e-4"]) == 0
    out = capsys.readouterr().out
    assert "lr: 0.0003" in out and "batch_size: 128" in out and "epoch: 5000" in out


def test_a_source_on_the_right_is_a_value_not_a_flag():
    from mospa.cli import _join_positions

    assert _join_positions(["sample", "--source-world", "-1.5,1.2,1", "--hop", "25"]) == \
        ["sample", "--source-world=-1.5,1.2,1", "--hop", "25"]
    assert _join_positions(["sample", "--source", "-.5,0,1"]) == ["sample", "--source=-.5,0,1"]
    assert _join_positions(["sample", "--source", "--steps", "2"]) == ["sample", "--source", "--steps", "2"]
    assert _join_positions(["sample", "--steps", "-1"]) == ["sample", "--steps", "-1"]
