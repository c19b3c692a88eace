"""The built-in synthetic dataset as a whole: layout, determinism, ears, data module, check."""

from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf
import torch

from mospa.cli import main
from mospa.config import compose
from mospa.data.layout import check_dataset, index_dataset
from mospa.synth.generate import SOURCE_POSITIONS, generate_dataset, plan_dataset, render_sequence


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    generate_dataset(root, sequences=30, seed=3, workers=2, progress=False)
    return root


def test_layout_and_shapes(synth):
    for name in ("audio.txt", "ssl.npy", "subject_ids.txt", "splits/crossmodal_train.txt", "synthetic.json"):
        assert (synth / name).is_file(), name
    idx = index_dataset(synth, {"0": "dull", "1": "neutral", "2": "sensitive"})
    assert [len(idx[s]) for s in ("train", "val", "test")] == [24, 3, 3]
    seq = idx["test"][0]
    assert len(seq.id) == 6 and seq.id[:3] == seq.audio_id
    z = np.load(seq.motion)
    assert z["betas"].shape == (300,) and z["poses"].shape == (1200, 55, 3)
    assert z["trans"].shape == (1200, 3) and z["sound_source"].shape == (1200, 3)
    for path in (seq.left, seq.right):
        info = sf.info(str(path))
        assert info.channels == 1 and info.duration == pytest.approx(10.0)
    assert np.load(synth / "ssl.npy").shape == (len(SOURCE_POSITIONS), 3) == (16, 3)
    labels = (synth / "audio.txt").read_text().split()
    assert len(labels) >= 2


@pytest.mark.slow
def test_deterministic_whatever_the_workers(synth, tmp_path):
    other = generate_dataset(tmp_path / "again", sequences=30, seed=3, workers=1, progress=False)
    for rel in ("splits/crossmodal_train.txt", "audio.txt"):
        assert (synth / rel).read_text() == (other / rel).read_text()
    some = sorted((synth / "motion").glob("*.npz"))[:3]
    for p in some:
        a, b = np.load(p), np.load(other / "motion" / p.name)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])
        wa = sf.read(synth / "audio" / (p.stem + "_l.wav"))[0]
        wb = sf.read(other / "audio" / (p.stem + "_l.wav"))[0]
        np.testing.assert_array_equal(wa, wb)
    third = generate_dataset(tmp_path / "seed4", sequences=30, seed=4, workers=1, progress=False)
    assert (synth / "audio.txt").read_text() != (third / "audio.txt").read_text() or not np.array_equal(
        np.load(some[0])["poses"], np.load(third / "motion" / some[0].name)["poses"])


def test_louder_ear_matches_source_side():
    """For every lateral location, the ear on the source's side (local +x = left) is louder
    while the sound plays."""
    specs, _ = plan_dataset(200, seed=1)
    checked = 0
    for spec in specs:
        az = SOURCE_POSITIONS[spec.location][0]
        if abs(az) not in (45, 90, 135) or checked >= 12:
            continue
        out = render_sequence(spec, seed=1)
        info = out["info"]
        sr = 30720
        a, b = int(info["onset_s"] * sr), int(min(info["offset_s"], info["onset_s"] + 1.0) * sr)
        if b - a < sr // 10:
            continue
        # the side at the sound's start, in the head's frame at that time (local SSL x sign)
        f = int(info["onset_s"] * 120)
        x = out["sound_source"][min(f, 1199), 0]
        if abs(x) < 0.3:
            continue
        left, right = (np.sqrt(np.mean(out["ears"][c, a:b] ** 2)) for c in (0, 1))
        assert (left > right) == (x > 0), (spec, left, right, x)
        checked += 1
    assert checked >= 6


@pytest.mark.slow
def test_reactions_point_the_right_way(synth):
    """Turn reactions end facing the source; flee reactions end farther from it."""
    from mospa.body.skeleton import Skeleton
    from mospa.data.motion import facing_direction

    items = json.loads((synth / "synthetic.json").read_text())["items"]
    sk = Skeleton.default()
    seen = {"turn": 0, "flee": 0}
    specs, _ = plan_dataset(90, seed=5)
    for spec in specs:
        out = render_sequence(spec, seed=5)
        r = out["reaction"]
        if r not in seen or spec.genre == 0:
            continue
        joints = sk.fk(torch.from_numpy(out["poses"]), torch.from_numpy(out["trans"])).numpy()
        ss = out["sound_source"]  # local (root) frame
        if r == "turn":
            # in the character's own frame the source ends up (nearly) straight ahead
            end = ss[-30:].mean(0)
            ang = np.degrees(np.arctan2(abs(end[0]), end[2]))
            assert ang < 35, (spec, ang)
        else:
            d0, d1 = np.linalg.norm(ss[0, [0, 2]]), np.linalg.norm(ss[-1, [0, 2]])
            assert d1 > d0 + 0.3, (spec, d0, d1)
        seen[r] += 1
        assert facing_direction(joints).shape[-1] == 3
    assert seen["turn"] >= 2 and seen["flee"] >= 1, seen
    assert items  # the index of what was generated is written


def test_data_module_loads_it_and_check_accepts_it(synth, capsys):
    from mospa.data.datamodule import SAMDataModule

    assert main(["data", "check", str(synth)]) == 0
    assert "OK" in capsys.readouterr().out
    cfg = compose([f"data.root={synth}", "data.feature_parts=[mfcc,rms]", "data.batch_size=4", "data.extract_workers=2"])
    assert check_dataset(synth, cfg.data).ok
    dm = SAMDataModule(cfg.data, cfg.body, progress=False)
    dm.prepare_data()
    dm.setup()
    b = next(iter(dm.train_dataloader()))
    assert b["motion"].shape == (4, 240, 300) and b["audio"].shape == (4, 240, 42)
    # the stored local SSL is the data module's ssl; the body stands on the ground
    assert torch.isfinite(b["motion"]).all()
    y = b["motion"][..., 3:75].reshape(4, 240, 24, 3)[..., 1]
    assert y.min() > -0.05


@pytest.mark.slow
def test_demo_end_to_end_small(tmp_path, capsys):
    """`mospa demo` at a tiny size: data, features, check, previews, training, samples."""
    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "data.synth.sequences=20", "trainer.max_epochs=2",
               "model.latent_dim=32", "model.num_heads=2", "model.ff_dim=64", "logger.wandb.enabled=false",
               "evaluator.max_epochs=2", "eval.repeats=2"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Demo finished" in text
    assert len(list((out / "previews").glob("preview_*.png"))) == 3
    assert (out / "train" / "checkpoints" / "last.ckpt").is_file()
    samples = list((out / "samples").glob("*.npz"))
    assert samples and np.load(samples[0])["motion"].shape == (240, 300)
    assert (out / "config.yaml").is_file()
    assert "| model |" in text and (out / "eval" / "eval.json").is_file()
    # the reaction: heard mode first (scored by the evaluation), then with the ground truth's
    # ears and track, then with the source placed in the world (the heard recipe's one hop)
    table = text.index("| model |")
    heard = text.index("heard mode: turn toward", table)
    gt = text.index("with the ground truth's ears and SSL track (gt mode: they carry the turn): turn toward", heard)
    world = text.index("with the source placed in the world (the model closes the loop, hops of 240 frames; "
                       "the ground truth's ears): turn toward", gt)
    assert table < heard < gt < world
    assert "FID " in text[heard:gt] and "the data's (about the root)" in text[heard:gt]
    assert json.loads((out / "eval" / "eval.json").read_text())["ssl_mode"] == "heard"


def test_test_sequences_sets_the_test_split_and_keeps_the_default():
    for n in (3, 30, 300, 380):
        specs, _ = plan_dataset(n, 5)
        counts = {k: sum(s.split == k for s in specs) for k in ("train", "val", "test")}
        assert counts["test"] == counts["val"] == max(1, round(n * 0.1))  # the 8:1:1 split as before
        assert sum(counts.values()) == n
    specs, _ = plan_dataset(380, 5, test_sequences=100)
    counts = {k: sum(s.split == k for s in specs) for k in ("train", "val", "test")}
    assert counts == {"train": 242, "val": 38, "test": 100}
    # the same sequences, only the split differs
    assert [(s.id, s.class_name) for s in specs] == [(s.id, s.class_name) for s in plan_dataset(380, 5)[0]]
    for bad in (0, 342):
        with pytest.raises(ValueError, match=r"data.synth.test_sequences=\d+: give 1 .. 341 for 380 sequences"):
            plan_dataset(380, 5, test_sequences=bad)


def test_a_set_of_other_sequences_or_seed_is_regenerated_not_reused(tmp_path, capsys):
    from mospa.data.datamodule import ensure_synthetic

    root = tmp_path / "syn"
    generate_dataset(root, sequences=3, seed=1, workers=1, progress=False)

    def ensure(*over):
        cfg = compose([f"data.synth.dir={root}", "data.synth.workers=1", *over])
        ensure_synthetic(cfg.data)
        return json.loads((root / "synthetic.json").read_text())

    stamp = (root / "synthetic.json").stat().st_mtime_ns
    assert ensure("data.synth.sequences=3", "data.synth.seed=1")["sequences"] == 3  # the same set: reused
    assert (root / "synthetic.json").stat().st_mtime_ns == stamp
    meta = ensure("data.synth.sequences=5", "data.synth.seed=1", "data.synth.test_sequences=2")
    assert (meta["sequences"], meta["seed"], meta["test_sequences"]) == (5, 1, 2)
    assert len((root / "splits" / "crossmodal_test.txt").read_text().split()) == 2
    assert "holds a synthetic set of sequences 3, test_sequences None" in capsys.readouterr().err
    meta = ensure("data.synth.sequences=5", "data.synth.seed=2", "data.synth.test_sequences=2")
    assert meta["seed"] == 2  # 5 - 1 val - 2 test: 2 train
    assert len((root / "splits" / "crossmodal_train.txt").read_text().split()) == 2
