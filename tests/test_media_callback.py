"""The wandb media callback: videos of fixed validation clips during training."""

from __future__ import annotations

import json
import math
import re
import subprocess
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from fakesam import write_fake_sam
from helpers import wandb_records
from mospa.config import compose
from mospa.media.callback import MediaCallback
from mospa.training.run import build_callbacks, train

TINY = [
    "experiment=demo",
    "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64", "model.audio_hidden=32",
    "data.batch_size=2", "data.feature_parts=[mfcc,rms,active]", "data.extract_workers=1",
    "diffusion.sample_steps=2", "train.sample_clips=0",
    "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "trainer.deterministic=true",
    "trainer.log_every_n_steps=1",
]


# ------------------------------------------------------------------ reading an offline wandb run
def history_rows(run_dir: Path) -> tuple[Path, list[dict]]:
    (wb,) = list((run_dir / "wandb").glob("offline-run-*"))
    (f,) = list(wb.glob("*.wandb"))
    rows = []
    for rec in wandb_records(f):
        if rec.WhichOneof("record_type") != "history":
            continue
        row: dict = {}
        for i in rec.history.item:  # a media value comes as nested keys: [key, "_type"], [key, "path"] ...
            path = [i.key] if i.key else list(i.nested_key)
            node = row
            for k in path[:-1]:
                node = node.setdefault(k, {})
            node[path[-1]] = json.loads(i.value_json)
        rows.append(row)
    return wb, rows


def ffmpeg_streams(path: Path) -> str:
    import imageio_ffmpeg

    res = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(path)],
                         capture_output=True, text=True, timeout=60)
    return "\n".join(ln for ln in res.stderr.splitlines() if "Stream #" in ln)


# ------------------------------------------------------------------ the real thing
@pytest.fixture(scope="module")
def sam(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=4, n_val=2, n_test=1, seconds=8.5, sr=16000)
    return root


@pytest.mark.slow  # two tiny trainings (about a minute on 2 cores)
def test_offline_wandb_run_gets_the_videos_and_training_is_unchanged(sam, tmp_path):
    on, off = tmp_path / "on", tmp_path / "off"
    base = [*TINY, f"data.root={sam}"]
    train(compose([*base, f"run.dir={on}", "train.media_every_n_epochs=1", "train.media_clips=2",
                   "train.media_size=[96,72]"]))
    train(compose([*base, f"run.dir={off}"]))

    # the run folder keeps each epoch's videos, with captions naming the clip
    for e in (0, 1):
        d = on / "media" / f"epoch_{e:04d}"
        assert sorted(p.name for p in d.iterdir()) == ["captions.json", "val_clip_0.mp4", "val_clip_1.mp4"]
        caps = json.loads((d / "captions.json").read_text())
        assert set(caps) == {"val_clip_0.mp4", "val_clip_1.mp4"} and all(f"epoch {e}" in c for c in caps.values())
    clip = on / "media" / "epoch_0001" / "val_clip_0.mp4"
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(clip))
    meta = reader.__next__()
    frames = sum(1 for _ in reader)
    assert tuple(meta["size"]) == (192, 72)  # generated and ground truth side by side
    assert frames == 240 and meta["fps"] == 30  # the whole 8-s validation window
    streams = ffmpeg_streams(clip)
    assert "Video: h264" in streams and "Audio: aac" in streams  # the clip's binaural audio is in it

    # the offline wandb run: the files under media/videos and the history rows naming them
    wb, rows = history_rows(on)
    media_rows = [r for r in rows if any(k.startswith("media/") for k in r)]
    assert [r["trainer/global_step"] for r in media_rows] == [2, 4]  # end of epoch 0 and 1 (2 steps each)
    ours = {p.read_bytes() for p in (on / "media").rglob("*.mp4")}
    for r in media_rows:
        assert {k for k in r if k.startswith("media/")} == {"media/val_clip_0", "media/val_clip_1"}
        for k in ("media/val_clip_0", "media/val_clip_1"):
            v = r[k]
            assert v["_type"] == "video-file" and v["path"].startswith("media/videos/")
            stored = wb / "files" / v["path"]
            assert stored.is_file() and stored.read_bytes() in ours
            assert re.fullmatch(r"epoch \d · val clip \d+ \((dull|neutral|sensitive)\)", v["caption"])
    assert len(list((wb / "files" / "media" / "videos").rglob("*.mp4"))) == 4

    # media off (the default): nothing rendered, nothing logged
    assert not (off / "media").exists()
    wb_off, rows_off = history_rows(off)
    assert rows_off and not any(k.startswith("media/") for r in rows_off for k in r)
    assert not (wb_off / "files" / "media").exists()
    # and the callback draws no random number of the training's: the weights are the same
    a = torch.load(on / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]
    b = torch.load(off / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)["state_dict"]
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)


# ------------------------------------------------------------------ units with fakes
T = 12


def _rot_y(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _clip(k: int) -> dict:
    """A window whose root turns about Y and walks, with a moving local source (metres)."""
    rng = np.random.default_rng(k)
    motion = np.zeros((T, 300), np.float32)
    theta = np.linspace(0.0, 1.5, T) + 0.3 * k
    root = np.stack([0.1 * np.arange(T), np.full(T, 0.9), 0.05 * np.arange(T) * k], axis=1)
    motion[:, 0:3] = root
    motion[:, 3:75] = rng.normal(size=(T, 72)) * 0.2 + np.repeat(root, 24, axis=0).reshape(T, 72)
    motion[:, 75:81] = np.stack([_rot_y(t)[:2].reshape(6) for t in theta])
    ssl = np.stack([np.full(T, 1.5), np.linspace(0, 0.5, T), np.linspace(-1, 1, T)], axis=1).astype(np.float32)
    return {"audio": torch.zeros(T, 4), "ssl": torch.from_numpy(ssl), "genre": torch.tensor(k % 3),
            "motion": torch.from_numpy((motion - 1.0) / 2.0), "id": f"00{k}1", "start": torch.tensor(0),
            "_theta": theta, "_root": root, "_motion": motion}


class FakeModule(torch.nn.Module):
    """generate(): the ground truth shifted by a draw of the generator it is given (and one of
    the global RNG, which the callback must keep away from training)."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(1, 1)
        self.calls: list[dict] = []

    @property
    def device(self):
        return torch.device("cpu")

    def denormalize(self, x):
        return x * 2.0 + 1.0

    def generate(self, batch, generator=None):
        shift = torch.rand(1, generator=generator)
        torch.rand(3)  # the global stream
        self.calls.append({"training": self.training, "shift": float(shift), "n": len(batch["audio"])})
        return self.denormalize(batch["motion"]) + shift


def _trainer(items, **kw):
    data = [{k: v for k, v in it.items() if not k.startswith("_")} for it in items]
    defaults = dict(is_global_zero=True, sanity_checking=False, fast_dev_run=False, current_epoch=0, max_epochs=5,
                    global_step=7, loggers=[], datamodule=None, val_dataloaders=DataLoader(data, batch_size=2))
    defaults.update(kw)
    return SimpleNamespace(**defaults)


@pytest.fixture
def fake_render(monkeypatch):
    calls = []

    def render_clip(joints, out, **kw):
        calls.append({"joints": joints, "out": Path(out), **kw})
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_bytes(b"fake mp4")
        return Path(out)

    import mospa.media.callback

    monkeypatch.setattr(mospa.media.callback, "render_clip", render_clip)  # where the callback uses it
    return calls


def test_clips_are_the_first_k_generated_with_the_seed_and_placed_in_the_world(tmp_path, fake_render):
    items = [_clip(k) for k in range(3)]
    cb = MediaCallback(tmp_path, every_n_epochs=1, clips=2, seed=123, fps=30, size=(100, 80), verbose=False)
    module = FakeModule()
    module.train()
    trainer = _trainer(items, current_epoch=3)

    torch.manual_seed(0)
    cb.on_validation_epoch_end(trainer, module)
    after = torch.rand(4)
    torch.manual_seed(0)
    assert torch.equal(after, torch.rand(4))  # the global random stream is where it was

    assert cb.errors == []
    (call,) = module.calls
    assert call["n"] == 2 and call["training"] is False and module.training  # eval while generating, restored
    assert call["shift"] == float(torch.rand(1, generator=torch.Generator().manual_seed(123)))
    assert [c["out"] for c in fake_render] == [tmp_path / "media" / "epoch_0003" / f"val_clip_{i}.mp4" for i in (0, 1)]
    for c, it in zip(fake_render, items[:2]):
        m = it["_motion"]
        np.testing.assert_allclose(c["gt_joints"], m[:, :75].reshape(T, 25, 3), atol=1e-5)
        np.testing.assert_allclose(c["joints"], m[:, :75].reshape(T, 25, 3) + call["shift"], atol=1e-5)
        # s_world = R_y(theta) s_local + p_root, written out
        s, th, p = it["ssl"].numpy().astype(np.float64), it["_theta"], it["_root"]
        ref = np.stack([np.cos(th) * s[:, 0] + np.sin(th) * s[:, 2] + p[:, 0],
                        s[:, 1] + p[:, 1],
                        -np.sin(th) * s[:, 0] + np.cos(th) * s[:, 2] + p[:, 2]], axis=1)
        np.testing.assert_allclose(c["source_world"], ref, atol=1e-5)
        assert c["fps"] == 30 and tuple(c["size"]) == (100, 80) and c["audio"] is None
        assert it["id"] in c["caption"] and "epoch 3" in c["caption"]
    caps = json.loads((tmp_path / "media" / "epoch_0003" / "captions.json").read_text())
    assert caps["val_clip_1.mp4"] == "epoch 3 · val clip 0011 (neutral)"

    # the same clips next time (read once), and the same seed
    trainer.current_epoch = 4
    cb.on_validation_epoch_end(trainer, module)
    assert [c["n"] for c in module.calls] == [2, 2] and module.calls[1]["shift"] == call["shift"]


def test_nothing_happens_off_rank_zero_or_in_the_sanity_check(tmp_path, fake_render):
    class Untouchable:
        def __getattr__(self, name):
            raise AssertionError(f"trainer.{name} read on a non-zero rank")

    module = FakeModule()
    cb = MediaCallback(tmp_path, every_n_epochs=1, clips=2, verbose=False)
    for trainer in (_trainer([_clip(0)], is_global_zero=False), _trainer([_clip(0)], sanity_checking=True)):
        trainer.val_dataloaders = Untouchable()
        trainer.loggers = Untouchable()
        cb.on_validation_epoch_end(trainer, module)
    assert module.calls == [] and fake_render == [] and not (tmp_path / "media").exists()


def test_schedule_every_n_epochs_and_the_last():
    cb = MediaCallback("unused", every_n_epochs=3, clips=1)
    assert [e for e in range(7) if cb.should_render(_trainer([], current_epoch=e, max_epochs=7))] == [2, 5, 6]
    assert [e for e in range(7) if cb.should_render(_trainer([], current_epoch=e, max_epochs=None))] == [2, 5]
    off = MediaCallback("unused", every_n_epochs=0, clips=2)
    assert not any(off.should_render(_trainer([], current_epoch=e, max_epochs=3)) for e in range(3))


def test_a_failed_render_warns_and_training_goes_on(tmp_path, monkeypatch):
    import mospa.media.callback
    from mospa.media import MediaError

    def broken(*a, **k):
        raise MediaError("ffmpeg is on holiday")

    monkeypatch.setattr(mospa.media.callback, "render_clip", broken)
    cb = MediaCallback(tmp_path, every_n_epochs=1, clips=1, verbose=False)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cb.on_validation_epoch_end(_trainer([_clip(0)]), FakeModule())
    assert any("ffmpeg is on holiday" in str(x.message) for x in w)
    assert len(cb.errors) == 1 and "epoch 0" in cb.errors[0]


def test_build_callbacks_adds_it_only_when_asked(tmp_path):
    def media(cfg):
        return [c for c in build_callbacks(cfg, tmp_path) if isinstance(c, MediaCallback)]

    assert media(compose(["experiment=demo"])) == []
    (cb,) = media(compose(["experiment=demo", "train.media_every_n_epochs=5", "train.media_clips=3", "run.seed=9",
                           "train.media_size=[200,150]"]))
    assert (cb.every, cb.clips, cb.seed, cb.size, cb.run_dir) == (5, 3, 9, (200, 150), tmp_path)
