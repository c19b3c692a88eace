"""The SAM layout reader and `mospa data check`: every kind of problem is found and named."""

from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf

from fakesam import write_fake_sam
from mospa.cli import main
from mospa.config import compose
from mospa.data.layout import DatasetError, check_dataset, index_dataset, load_motion, parse_id


@pytest.fixture
def sam(tmp_path):
    root = tmp_path / "SAM"
    splits = write_fake_sam(root, n_train=3, n_val=1, n_test=1, seconds=2.0, sr=16000)
    return root, splits


def _check(root):
    return check_dataset(root, compose([f"data.root={root}"]).data)


def test_good_folder_passes(sam):
    root, splits = sam
    rep = _check(root)
    assert rep.ok, rep.problems
    assert [s.id for s in rep.sequences["train"]] == splits["train"]
    assert rep.seconds[splits["test"][0]] == pytest.approx(2.0)
    assert len(rep.labels) >= 1


def test_parse_id_uses_genre_map():
    assert parse_id("0123", {"0": "dull", "1": "neutral", "3": "sensitive"}) == ("012", 2)
    assert parse_id("0121", {"1": "dull"}) == ("012", 0)
    with pytest.raises(DatasetError, match="genre digit '5'"):
        parse_id("0125", {"0": "dull"})
    with pytest.raises(DatasetError, match="SAM convention"):
        parse_id("ab1", {"1": "dull"})


def test_flat_poses_are_read(sam):
    root, splits = sam
    raw = np.load(root / "motion" / f"{splits['train'][1]}.npz")
    assert raw["poses"].shape[1] == 165
    m = load_motion(root / "motion" / f"{splits['train'][1]}.npz")
    assert m["poses"].shape[1:] == (55, 3)
    np.testing.assert_array_equal(m["poses"].reshape(-1, 165), raw["poses"])


@pytest.mark.parametrize(
    "breakage, expect",
    [
        ("missing_ear", "_r.wav: right-ear audio file is missing"),
        ("stereo_ear", "must be mono"),
        ("rate_mismatch", "sample rate"),
        ("length_mismatch", "apart"),
        ("nan_motion", "NaN"),
        ("nan_audio", "NaN or infinite samples"),
        ("missing_motion", ".npz: motion file is missing"),
        ("empty_wav", "empty"),
        ("truncated_wav", "truncated"),
        ("random_npz", "motion file is corrupt"),
        ("truncated_npz", "motion file is corrupt"),
        ("empty_npz", "motion file is corrupt"),
    ],
)
def test_each_problem_is_named(sam, breakage, expect):
    root, splits = sam
    sid = splits["train"][0]
    left, right, mot = root / "audio" / f"{sid}_l.wav", root / "audio" / f"{sid}_r.wav", root / "motion" / f"{sid}.npz"
    y, sr = sf.read(left, dtype="float32")
    if breakage == "missing_ear":
        right.unlink()
    elif breakage == "stereo_ear":
        sf.write(left, np.stack([y, y], 1), sr)
    elif breakage == "rate_mismatch":
        sf.write(right, y, sr // 2)
    elif breakage == "length_mismatch":
        z = dict(np.load(mot))
        z["poses"], z["trans"], z["sound_source"] = (np.concatenate([z[k]] * 2) for k in ("poses", "trans", "sound_source"))
        np.savez(mot, **z)
    elif breakage == "nan_motion":
        z = dict(np.load(mot))
        z["trans"][3, 1] = np.nan
        np.savez(mot, **z)
    elif breakage == "nan_audio":
        y[100] = np.nan
        sf.write(left, y, sr, subtype="FLOAT")
    elif breakage == "missing_motion":
        mot.unlink()
    elif breakage == "empty_wav":
        sf.write(left, np.zeros(0, np.float32), sr)
    elif breakage == "truncated_wav":  # the header still promises the whole clip
        left.write_bytes(left.read_bytes()[:2000])
    elif breakage == "random_npz":
        mot.write_bytes(np.random.default_rng(0).bytes(3000))
    elif breakage == "truncated_npz":
        mot.write_bytes(mot.read_bytes()[:500])
    elif breakage == "empty_npz":
        mot.write_bytes(b"")
    rep = _check(root)
    assert not rep.ok
    assert any(expect in p for p in rep.problems), rep.problems
    assert not any("allow_pickle" in p for p in rep.problems), rep.problems
    assert any(sid in p for p in rep.problems)
    with pytest.raises(DatasetError, match=sid):
        rep.raise_if_bad()


def test_split_id_without_files(sam):
    root, _ = sam
    with open(root / "splits" / "crossmodal_val.txt", "a") as fh:
        fh.write("9990\n")
    rep = _check(root)
    assert any("9990_l.wav" in p for p in rep.problems)


def test_missing_split_file(sam):
    root, _ = sam
    (root / "splits" / "crossmodal_test.txt").unlink()
    with pytest.raises(DatasetError, match="crossmodal_test.txt"):
        index_dataset(root, {"0": "dull", "1": "neutral", "2": "sensitive"})


def test_ignore_list_drops_ids(sam):
    root, splits = sam
    (root / "ignore_list.txt").write_text(splits["train"][0] + "\n")
    idx = index_dataset(root, {"0": "dull", "1": "neutral", "2": "sensitive"})
    assert splits["train"][0] not in [s.id for s in idx["train"]]


def test_check_command_exit_codes(sam, capsys):
    root, splits = sam
    assert main(["data", "check", str(root)]) == 0
    out = capsys.readouterr().out
    assert "train" in out and "OK" in out and "2272" in out
    (root / "audio" / f"{splits['test'][0]}_l.wav").unlink()
    assert main(["data", "check", str(root)]) == 1
    assert f"{splits['test'][0]}_l.wav" in capsys.readouterr().out
