"""Held ears (data.ears_hold, issue 24): training windows whose ears are what heard mode feeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch

from mospa.config import compose
from mospa.config.compose import ConfigError
from mospa.config.validate import check_config
from mospa.data import held_ears as H
from mospa.data.audio import extract_features, part_slices, recipe_options
from mospa.data.datamodule import SAMDataModule, WindowDataset, hold_ssl, sequence_vectors
from mospa.data.layout import DatasetError
from mospa.data.mirror import mirror_audio_features, mirror_ssl
from mospa.data.motion import mirror_vector
from mospa.synth.generate import generate_dataset

PARTS = ["mfcc", "mfcc_delta", "chroma_stft", "onset", "beats", "rms", "active"]  # experiment=demo's
HOLDS = [0, 120]
W = 240


def _cfg(root, cache, *extra):
    return compose([f"data.root={root}", f"data.cache_dir={cache}", "data.extract_workers=1",
                    f"data.feature_parts=[{','.join(PARTS)}]", f"data.ears_hold_frames=[{','.join(map(str, HOLDS))}]",
                    *extra])


# every test here shares a module fixture that renders and caches held ears (15-18 s): the
# module runs in make test, not in make test-fast
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    """A tiny synthetic set prepared twice: ears_hold=0 (nothing held-ear made), then ears_hold=1."""
    tmp = tmp_path_factory.mktemp("held_ears")
    root = generate_dataset(tmp / "data", sequences=8, seed=4, workers=1, progress=False)
    cache = tmp / "cache"
    off = SAMDataModule(_cfg(root, cache).data, _cfg(root, cache).body, progress=False)
    off.prepare_data()
    made_when_off = (cache / "held_ears").exists()
    cfg = _cfg(root, cache, "data.ears_hold=1")
    dm = SAMDataModule(cfg.data, cfg.body, progress=False)
    dm.prepare_data()
    dm.setup()
    return {"root": root, "cache": cache, "cfg": cfg, "dm": dm, "made_when_off": made_when_off}


def _inputs(held, i):
    dm, cfg = held["dm"], held["cfg"]
    seq = dm._index()["train"][i]
    vec, _ = sequence_vectors(seq, cfg.data, cfg.body)
    return seq, vec


def test_only_the_train_split_and_only_when_on(held):
    dm = held["dm"]
    assert not held["made_when_off"]
    files = sorted((held["cache"] / "held_ears").glob("*.npy"))
    train = dm._index()["train"]
    assert len(files) == len(train) and {f.name.split("-")[0] for f in files} == {s.id for s in train}
    ds = dm.datasets["train"]
    assert ds.ears_hold == 1.0 and ds.hold_frames == HOLDS
    assert len(ds.held) == len(ds.windows) and ds.held[0].shape == (len(HOLDS), W, dm.audio_dim)
    for split in ("val", "test"):
        assert dm.datasets[split].ears_hold == 0.0 and dm.datasets[split].held is None


def test_k0_is_an_independent_render_from_frame_0s_head(held):
    """k = 0: the cached features are the recipe on the window's mono rendered, by mospa.generation.heard's
    own functions, with the head fixed at frame 0's pose (the window starts at frame 0 here: no
    context before it)."""
    from mospa.data.heard_sources import heard_window_for
    from mospa.generation.heard import SAMPLE_RATE, head_pose, render_hop, renderer_fn

    dm, cfg = held["dm"], held["cfg"]
    ds = dm.datasets["train"]
    differs = []
    for i, (si, start) in enumerate(ds.windows):
        assert start == 0
        seq, vec = _inputs(held, si)
        win = heard_window_for(cfg.data, cfg.body, seq.id, 0, length=W + 2)
        pos, rot = head_pose(np.asarray(vec[:W], np.float64))
        m = W + 2
        track_pos, track_rot = np.repeat(pos[:1], m, 0), np.repeat(rot[:1], m, 0)
        ears = render_hop(renderer_fn("spherical"), win.mono, win.source_world.astype(np.float64),
                          track_pos, track_rot, 0, 0, W * 1024)
        want = extract_features(ears[0], ears[1], SAMPLE_RATE, parts=PARTS, fps=30, **recipe_options(cfg.data))[:W]
        np.testing.assert_allclose(np.asarray(ds.held[i][0]), want, rtol=1e-5, atol=1e-5)
        # ... and served: ears_hold=1 with k = 0 only serves exactly those features
        one = WindowDataset(ds.sequences, ds.windows, W, ears_hold=1.0, held=[h[:1] for h in ds.held], hold_frames=[0])
        item = one[i]
        np.testing.assert_array_equal(item["audio"].numpy(), want.astype(np.float32))
        rms = part_slices(PARTS)["rms"]
        ild_held = np.log(want[:, rms[0]] + 1e-6) - np.log(want[:, rms[1]] + 1e-6)
        gt = np.asarray(ds.sequences[si].audio[:W])
        ild_gt = np.log(gt[:, rms[0]] + 1e-6) - np.log(gt[:, rms[1]] + 1e-6)
        differs.append(float(np.abs(ild_held - ild_gt).max()))
    assert max(differs) > 0.1  # a head that moves: holding it changes the ears' level difference


def test_nothing_held_reproduces_the_datasets_own_ears(held):
    """k = window (nothing held): the render path gives the written ears (the generator rendered
    them at 120 fps, here the track is at 30 fps, the wavs are 16-bit) and the recipe on them the
    cached features: exactly for the level parts; the release's recipe has clip-wide steps (mfcc
    dB reference, beats, tuning), so the other parts only on the whole close."""
    dm, cfg = held["dm"], held["cfg"]
    ds = dm.datasets["train"]
    sl = part_slices(PARTS)
    for i, (si, start) in enumerate(ds.windows[:3]):
        seq, vec = _inputs(held, si)
        mono, source, hp, hr = H.sequence_inputs(cfg.data, cfg.body, seq, vec)
        first, lo, hi = H.segment_span(start, W, PARTS)
        seg = H.held_segment(mono, source, hp, hr, start + W, first, lo, hi)
        wav = np.stack([sf.read(str(p), dtype="float32")[0] for p in (seq.left, seq.right)])[:, lo:hi]
        err = np.linalg.norm(seg - wav) / np.linalg.norm(wav)
        assert err < 0.03
        held0 = H.held_segment(mono, source, hp, hr, start, first, lo, hi)
        assert np.linalg.norm(held0 - wav) / np.linalg.norm(wav) > 5 * err  # holding from frame 0: other ears
        feats = H.held_window_features(mono, source, hp, hr, start, W, [W], parts=PARTS,
                                       recipe=recipe_options(cfg.data))[0]
        cached = np.asarray(ds.sequences[si].audio[start:start + W])
        for part in ("rms",):
            for s in sl[part]:
                np.testing.assert_allclose(feats[:, s], cached[:, s], atol=1e-4)
        for s in sl["active"]:
            assert np.mean(feats[:, s] == cached[:, s]) > 0.99
        for s in sl["mfcc"]:  # mostly equal: the dB of near-silent frames magnifies the tiny differences
            assert np.median(np.abs(feats[:, s] - cached[:, s])) < 1e-2 * np.abs(cached[:, s]).max()


def test_served_ssl_is_held_from_the_same_k_and_mirrored_after(held):
    dm = held["dm"]
    ds = dm.datasets["train"]
    for j, k in enumerate(HOLDS):
        one = WindowDataset(ds.sequences, ds.windows, W, ears_hold=1.0, held=[h[j:j + 1] for h in ds.held],
                            hold_frames=[k], ssl_hold=1.0)  # ssl_hold applies to the other windows only
        mir = WindowDataset(ds.sequences, ds.windows, W, ears_hold=1.0, held=[h[j:j + 1] for h in ds.held],
                            hold_frames=[k], mirror=1.0)
        for i, (si, start) in enumerate(ds.windows[:3]):
            s = ds.sequences[si]
            motion = np.asarray(s.motion[start:start + W], np.float32)
            ssl = np.asarray(s.ssl[start:start + W], np.float32)
            want = hold_ssl(ssl, motion, k)
            item = one[i]
            np.testing.assert_array_equal(item["ssl"].numpy(), want)
            np.testing.assert_array_equal(item["audio"].numpy(), np.asarray(ds.held[i][j]))
            if k > 0:
                np.testing.assert_array_equal(item["ssl"].numpy()[:k], ssl[:k])
            m = mir[i]
            np.testing.assert_allclose(m["ssl"].numpy(), mirror_ssl(want), atol=1e-6)
            np.testing.assert_array_equal(m["audio"].numpy(), mirror_audio_features(np.asarray(ds.held[i][j])))
            np.testing.assert_allclose(m["motion"].numpy(), mirror_vector(motion), atol=1e-6)


def test_share_of_held_windows(held):
    ds = held["dm"].datasets["train"]
    half = WindowDataset(ds.sequences, ds.windows, W, ears_hold=0.5, held=ds.held, hold_frames=HOLDS)
    torch.manual_seed(0)
    n = 200
    hits = 0
    for t in range(n):
        i = t % len(ds)
        si, start = ds.windows[i]
        gt = np.asarray(ds.sequences[si].audio[start:start + W])
        hits += not np.array_equal(half[i]["audio"].numpy(), gt)
    assert 0.35 < hits / n < 0.65


def test_cache_is_reused_and_rebuilt_when_invalid(held, monkeypatch):
    cfg = held["cfg"]
    calls = []
    real = H.compute_sequence
    monkeypatch.setattr(H, "compute_sequence", lambda job: calls.append(job[2].id) or real(job))
    SAMDataModule(cfg.data, cfg.body, progress=False).prepare_data()
    assert calls == []
    victim = sorted((held["cache"] / "held_ears").glob("*.npy"))[0]
    victim.write_bytes(b"not an npy")
    SAMDataModule(cfg.data, cfg.body, progress=False).prepare_data()
    assert calls == [victim.name.split("-")[0]]
    dm = SAMDataModule(cfg.data, cfg.body, progress=False)
    dm.setup()
    assert len(dm.datasets["train"].held) == len(held["dm"].datasets["train"].windows)


def test_key_follows_the_hold_frames_and_the_recipe(held):
    cfg, dm = held["cfg"], held["dm"]
    seq = dm._index()["train"][0]
    base = H.held_entry(seq, cfg.data, cfg.body, held["cache"])
    for extra in ("data.ears_hold_frames=[0,121]", "data.features.beat_pool=max", "data.canonicalize=true",
                  "data.stride=60"):
        other = _cfg(held["root"], held["cache"], "data.ears_hold=1", extra)
        assert H.held_entry(seq, other.data, other.body, held["cache"]) != base, extra
    same = _cfg(held["root"], held["cache"], "data.ears_hold=0.3")
    assert H.held_entry(seq, same.data, same.body, held["cache"]) == base


def test_setup_without_the_cache_is_a_clear_error(held, tmp_path):
    import shutil

    cache = tmp_path / "c"
    shutil.copytree(held["cache"] / "features", cache / "features")
    cfg = _cfg(held["root"], cache, "data.ears_hold=1")
    with pytest.raises(DatasetError, match="held-ear cache entry .* run prepare_data"):
        SAMDataModule(cfg.data, cfg.body, progress=False).setup()


def test_fake_sam_refuses_ears_hold_before_any_work(tmp_path):
    from fakesam import write_fake_sam

    write_fake_sam(tmp_path / "sam", n_train=2, n_val=1, n_test=1, seconds=8.5)
    cfg = compose([f"data.root={tmp_path / 'sam'}", f"data.cache_dir={tmp_path / 'c'}", "data.ears_hold=0.5",
                   "data.extract_workers=1"])
    with pytest.raises(DatasetError) as e:
        SAMDataModule(cfg.data, cfg.body, validate=False, progress=False).prepare_data()
    msg = str(e.value)
    assert "\n" not in msg and "data.ears_hold=0.5" in msg and "dry mono" in msg and "data.ears_hold=0" in msg
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("override", ["data.ears_hold=2", "data.ears_hold=-0.1",
                                      "data.ears_hold_frames=[0,240]", "data.ears_hold_frames=[-1]",
                                      "data.ears_hold_frames=[]"])
def test_config_ranges_are_refused(override):
    with pytest.raises(ConfigError, match="data.ears_hold"):
        check_config(compose(["data.ears_hold=0.5", override]))


def test_config_defaults_and_heard_demo():
    cfg = compose([])
    check_config(cfg)
    assert cfg.data.ears_hold == 0.0 and list(cfg.data.ears_hold_frames) == [0, 60, 120, 180, 210]
    check_config(compose(["data.window=120"]))  # off: the default hold frames are not checked
    check_config(compose(["data.ears_hold=0.5", "data.window=120", "data.ears_hold_frames=[0,90]"]))
    demo, heard = compose(["experiment=demo"]), compose(["experiment=heard_demo"])
    check_config(heard)
    assert demo.data.ears_hold == 0.0 and heard.data.ears_hold == 1.0 and heard.data.ssl_hold == 0.0
    from omegaconf import OmegaConf

    a, b = OmegaConf.to_container(demo), OmegaConf.to_container(heard)
    changed = {  # heard_demo is the demo recipe plus these, each marked "heard:" in its file
        ("data", "ears_hold"): 1.0, ("data", "ears_hold_frames"): [0], ("sample", "hop"): 240,
        ("diffusion", "cond_drop"): {"audio": 0.1, "ssl": 0.25, "genre": 0.0}, ("diffusion", "guidance"): 2.5,
        ("loss", "terms"): ["data", "geo", "foot", "traj", "rot", "accel"],
        ("loss", "weights"): {**a["loss"]["weights"], "accel": 0.0}, ("eval", "ssl"): "heard",
        ("loss", "schedule"): [{"epoch": 0, "fraction": 0.6667, "weights": {"accel": 2000.0}}],
        ("model", "output_lowpass"): 2.5, ("loss", "root_weight"): 30.0,
    }
    # the last third of the run: at the demo's 33 epochs the term is on from epoch 23, as before
    from mospa.training.module import MotionDiffusionModule

    assert heard.trainer.max_epochs == 33
    assert MotionDiffusionModule.resolved_schedule(b["loss"]["schedule"], 33)[0]["epoch"] == 23
    for (section, key), value in changed.items():
        assert b[section][key] == value and a[section][key] != value, (section, key)
        b[section][key] = a[section][key]
    for c in (a, b):
        c.pop("choices")
    assert a == b
    text = (Path(__file__).resolve().parents[1] / "configs" / "experiment" / "heard_demo.yaml").read_text()
    assert text.count("# heard:") == 7


@pytest.mark.slow
def test_worker_processes_give_the_same_entries(held, tmp_path):
    """data.extract_workers=2 (the first job in this process, the rest in a pool): the same entries."""
    import shutil

    from mospa.data.audio import feature_dims

    cache = tmp_path / "c"
    shutil.copytree(held["cache"] / "features", cache / "features")
    cfg = _cfg(held["root"], cache, "data.ears_hold=1", "data.extract_workers=2")
    seqs = held["dm"]._index()["train"][:3]
    paths = H.build_held_cache(seqs, cfg.data, cfg.body, cache, workers=2, progress=False)
    dims = feature_dims(PARTS)
    from mospa.data.cache import load_held

    for seq in seqs:
        mine = load_held(paths[seq.id], dims, len(HOLDS), W)
        ref = load_held(H.held_entry(seq, held["cfg"].data, held["cfg"].body, held["cache"]), dims, len(HOLDS), W)
        assert paths[seq.id].name == H.held_entry(seq, held["cfg"].data, held["cfg"].body, held["cache"]).name
        # to float32 rounding: a worker runs one BLAS thread
        np.testing.assert_allclose(np.asarray(mine), np.asarray(ref), rtol=1e-4, atol=1e-4)
