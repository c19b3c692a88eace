"""SAMDataModule on a small SAM-layout folder written by the test."""

from __future__ import annotations

import numpy as np
import torch
import pytest

from fakesam import write_fake_sam
from mospa.config import compose
from mospa.data.audio import feature_dims, features_from_files
from mospa.data.cache import cache_key, cache_path
from mospa.data.datamodule import SAMDataModule, first_windows, train_windows
from mospa.data.layout import DatasetError


@pytest.fixture(scope="module")
def sam(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    # 12.5 s at 120 fps -> 375 frames at 30 fps: two training windows (0, 120) each.
    splits = write_fake_sam(root, n_train=3, n_val=1, n_test=2, seconds=12.5, sr=16000)
    return root, splits


def _dm(root, *over):
    cfg = compose([f"data.root={root}", "data.batch_size=2", "data.extract_workers=1", *over])
    return SAMDataModule(cfg.data, cfg.body, progress=False), cfg


def test_window_index():
    assert train_windows([375, 240, 239], 240, 120) == [(0, 0), (0, 120), (1, 0)]
    assert first_windows([375, 240, 239], 240) == [(0, 0), (1, 0)]


@pytest.mark.slow
def test_batches_shapes_and_windows(sam):
    root, splits = sam
    dm, cfg = _dm(root)
    dm.prepare_data()
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 2 * len(splits["train"])
    assert len(dm.datasets["test"]) == len(splits["test"])
    b = next(iter(dm.train_dataloader()))
    D = feature_dims(list(cfg.data.feature_parts))
    assert D == 2272 == dm.audio_dim
    assert b["audio"].shape == (2, 240, D)
    assert b["ssl"].shape == (2, 240, 3)
    assert b["motion"].shape == (2, 240, 300)
    assert b["genre"].dtype.is_floating_point is False and b["genre"].shape == (2,)
    assert len(b["id"]) == 2
    tb = next(iter(dm.test_dataloader()))
    assert tb["start"].tolist() == [0, 0]
    assert list(tb["id"]) == splits["test"]


def test_cached_features_are_the_clip_features(sam):
    root, splits = sam
    dm, cfg = _dm(root)
    dm.prepare_data()
    dm.setup()
    sid = splits["test"][0]
    direct = features_from_files(root / "audio" / f"{sid}_l.wav", root / "audio" / f"{sid}_r.wav")
    item = dm.datasets["test"][0]
    np.testing.assert_allclose(item["audio"].numpy(), direct[:240], rtol=0, atol=1e-6)
    # genre index from the id's last digit via data.genre_map
    assert int(item["genre"]) == {"0": 0, "1": 1, "2": 2}[sid[-1]]


@pytest.mark.slow
def test_the_causal_recipe_has_its_own_cache_entries(sam):
    root, splits = sam
    dm, cfg = _dm(root, "data.feature_parts=[mfcc,onset,rms]")
    dmc, cfgc = _dm(root, "data.feature_parts=[mfcc,onset,rms]", "data.features.causal=true")
    for d in (dm, dmc):
        d.prepare_data()
        d.setup()
    sid = splits["test"][0]
    direct = features_from_files(root / "audio" / f"{sid}_l.wav", root / "audio" / f"{sid}_r.wav",
                                 parts=["mfcc", "onset", "rms"], causal=True)
    np.testing.assert_allclose(dmc.datasets["test"][0]["audio"].numpy(), direct[:240], rtol=0, atol=1e-6)
    a, c = dm.datasets["test"][0]["audio"].numpy(), dmc.datasets["test"][0]["audio"].numpy()
    assert np.abs(a - c).max() > 1e-3  # other numbers, not the default's entry served again
    assert len(list((root / "cache" / "features").glob(f"{sid}-*.npy"))) >= 2


def test_feature_parts_change_width(sam):
    root, _ = sam
    dm, _ = _dm(root, "data.feature_parts=[mfcc,mfcc_delta,rms]")
    dm.prepare_data()
    dm.setup()
    assert dm.audio_dim == 2 * 41
    assert dm.datasets["train"][0]["audio"].shape == (240, 82)


def test_corrupt_cache_is_rebuilt(sam):
    root, splits = sam
    dm, cfg = _dm(root)
    dm.prepare_data()
    seq = dm._index()["train"][0]
    path = cache_path(root / "cache", seq, cache_key(seq, list(cfg.data.feature_parts), 30))
    good = np.load(path)
    path.write_bytes(path.read_bytes()[:1000])  # truncated, as by a killed writer
    dm2, _ = _dm(root)
    with pytest.raises(DatasetError, match="cache"):
        dm2.setup()
    dm2.prepare_data()
    np.testing.assert_array_equal(np.load(path), good)
    assert not list(path.parent.glob(".*"))  # no temporary files left


def test_batch_size_must_divide_world_size(sam):
    root, _ = sam
    dm, _ = _dm(root, "data.batch_size=3")

    class FakeTrainer:
        world_size = 2

    dm.trainer = FakeTrainer()
    with pytest.raises(DatasetError, match="divisible"):
        dm.setup()


def test_normalize_motion_switch(sam):
    root, _ = sam
    dm, _ = _dm(root, "data.normalize_motion=true")
    dm.prepare_data()
    dm.setup()
    motion = np.concatenate([s.motion for s in dm.splits["train"]])
    x = np.stack([dm.datasets["train"][i]["motion"].numpy() for i in range(len(dm.datasets["train"]))])
    raw = np.stack([dm.splits["train"][si].motion[st:st + 240] for si, st in dm.datasets["train"].windows])
    np.testing.assert_allclose(x, (raw - motion.mean(0)) / np.maximum(motion.std(0), 1e-5), atol=2e-4, rtol=1e-4)
    assert list((root / "cache").glob("motion_stats-*.npz"))


def test_mirror_augment_serves_the_mirrored_window():
    from mospa.data.datamodule import Sequence, WindowDataset
    from mospa.data.motion import mirror_vector

    rng = np.random.default_rng(0)
    seq = Sequence(id="000_0", genre=1, audio=rng.normal(size=(50, 8)).astype(np.float32),
                   ssl=rng.normal(size=(50, 3)).astype(np.float32), motion=rng.normal(size=(50, 300)).astype(np.float32))
    plain = WindowDataset([seq], [(0, 5)], 40)[0]
    always = WindowDataset([seq], [(0, 5)], 40, mirror=1.0)[0]
    np.testing.assert_allclose(always["motion"].numpy(), mirror_vector(plain["motion"].numpy()), atol=1e-6)
    np.testing.assert_array_equal(always["audio"].numpy(), np.concatenate([plain["audio"][:, 4:], plain["audio"][:, :4]], 1))
    np.testing.assert_array_equal(always["ssl"].numpy(), plain["ssl"].numpy() * [-1, 1, 1])
    # the source data is never changed in place, and p = 0.5 serves both
    np.testing.assert_array_equal(WindowDataset([seq], [(0, 5)], 40)[0]["ssl"].numpy(), plain["ssl"].numpy())
    torch.manual_seed(0)
    half = WindowDataset([seq], [(0, 5)], 40, mirror=0.5)
    flips = [bool(np.allclose(half[0]["ssl"].numpy(), always["ssl"].numpy())) for _ in range(40)]
    assert 5 < sum(flips) < 35
    # motion_window: the window as the data holds it, whatever the augmentation and stats
    from mospa.data.motion import MotionStats

    stats = MotionStats.from_vectors([seq.motion])
    served = WindowDataset([seq], [(0, 5)], 40, stats, mirror=1.0, ssl_hold=1.0)
    np.testing.assert_array_equal(served.motion_window(0), seq.motion[5:45])
    assert not np.allclose(served[0]["motion"].numpy(), seq.motion[5:45], atol=1e-3)
