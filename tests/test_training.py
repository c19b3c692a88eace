"""Training: the LightningModule, loss-weight schedule, run folder, resume, errors, sampling."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import soundfile as sf
import torch

from fakesam import write_fake_sam
from mospa.config import compose
from mospa.training.module import MotionDiffusionModule
from mospa.training.run import TrainingError, train

TINY = [
    "experiment=demo",
    "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64", "model.audio_hidden=32",
    "data.batch_size=2", "data.feature_parts=[mfcc,rms,active]", "data.extract_workers=1",
    "diffusion.sample_steps=2", "train.sample_clips=1", "train.sample_every_n_epochs=1",
    "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "trainer.deterministic=true",
    "trainer.log_every_n_steps=1",
]


@pytest.fixture(scope="module")
def sam(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=4, n_val=2, n_test=2, seconds=8.5, sr=16000)
    return root


def tiny_cfg(root, run_dir, *over):
    return compose([*TINY, f"data.root={root}", f"run.dir={run_dir}", *over])


def read_metrics(run_dir: Path) -> list[dict]:
    with open(run_dir / "metrics.csv") as fh:
        return list(csv.DictReader(fh))


def test_loss_weights_follow_the_paper_schedule(sam):
    cfg = compose([*TINY, f"data.root={sam}", "loss=paper", "loss.root_weight=0"])
    m = MotionDiffusionModule(cfg, audio_dim=10)
    assert m.loss_weights(0) == {"data": 1, "geo": 1, "foot": 1, "traj": 1, "rot": 1, "root": 0, "accel": 0}
    # loss_weights takes Lightning's 0-based epoch; loss.schedule counts epochs from 1, as the
    # release's `if self.epoch >= 5000` (epoch = index + 1): the raise starts at index 4999.
    assert m.loss_weights(4998)["traj"] == 1 and m.loss_weights(4999)["traj"] == 3
    assert m.loss_weights(4999)["rot"] == 3 and m.loss_weights(4998)["rot"] == 1
    assert m.loss_weights(5999)["rot"] == 3 and m.loss_weights(5999)["data"] == 1
    off = MotionDiffusionModule(compose([*TINY, "loss.terms=[data,traj]"]), audio_dim=10)
    assert off.loss_weights(0)["geo"] == 0 and off.loss_weights(0)["traj"] == 1


def test_a_schedule_entry_given_as_a_fraction_moves_with_the_budget(sam, tmp_path):
    """loss.schedule's fraction: floor(fraction * the run's epochs) + 1, from the fit's own steps."""
    resolve = MotionDiffusionModule.resolved_schedule
    entry = [{"epoch": 0, "fraction": 0.6667, "weights": {"accel": 2000.0}}]
    assert resolve(entry, 33) == [{"epoch": 23, "weights": {"accel": 2000.0}}]  # heard_demo's epoch 23 of 33
    assert resolve(entry, 99)[0]["epoch"] == 67  # at 3x the budget, still the last third
    assert resolve([{"epoch": 5, "fraction": 0.0, "weights": {}}], 10)[0]["epoch"] == 1
    assert resolve([{"epoch": 5, "fraction": None, "weights": {}}], 10)[0]["epoch"] == 5
    m = MotionDiffusionModule(compose([*TINY, "loss.schedule=[{fraction: 0.5, weights: {traj: 3.0}}]"]), audio_dim=10)
    with pytest.raises(RuntimeError, match="inside a fit"):
        m.loss_weights(0)
    # a real fit of 4 epochs (4 training windows, batch 2: 2 steps an epoch) switches at epoch 3
    run = tmp_path / "run"
    train(tiny_cfg(sam, run, "loss.schedule=[{fraction: 0.5, weights: {traj: 3.0}}]", "trainer.max_epochs=4",
                   "train.sample_clips=0"))
    traj = [float(r["loss_weight/traj"]) for r in read_metrics(run) if r.get("loss_weight/traj")]
    assert traj == [1.0, 1.0, 3.0, 3.0]
    # the same entry capped by max_steps: 4 steps = 2 epochs, so it switches at epoch 2
    run2 = tmp_path / "run2"
    train(tiny_cfg(sam, run2, "loss.schedule=[{fraction: 0.5, weights: {traj: 3.0}}]", "trainer.max_epochs=100",
                   "trainer.max_steps=4", "train.sample_clips=0"))
    traj = [float(r["loss_weight/traj"]) for r in read_metrics(run2) if r.get("loss_weight/traj")]
    assert traj == [1.0, 3.0]
    from mospa.config.validate import check_config

    with pytest.raises(Exception, match=r"loss.schedule.0.fraction"):
        check_config(compose([*TINY, "loss.schedule=[{fraction: 1.5, weights: {traj: 3.0}}]"]))
    with pytest.raises(Exception, match=r"fraction.*trainer.max_time.*stops the run"):  # a time-bound run has no known length
        check_config(compose([*TINY, "loss.schedule=[{fraction: 0.5, weights: {traj: 3.0}}]",
                              "trainer.max_time={minutes: 3}"]))
    check_config(compose([*TINY, "loss.schedule=[{epoch: 2, weights: {traj: 3.0}}]", "trainer.max_time={minutes: 3}"]))


def test_train_writes_run_folder_logs_and_checkpoints(sam, tmp_path):
    run = tmp_path / "run"
    out = train(tiny_cfg(sam, run, "loss.schedule=[{epoch: 2, weights: {traj: 3.0}}]"))
    assert out == run.resolve()
    for name in ("config.yaml", "run.json", "metrics.csv", "checkpoints/last.ckpt"):
        assert (run / name).is_file(), name
    assert list((run / "checkpoints").glob("best-*.ckpt"))
    assert list((run / "wandb").glob("offline-run-*"))
    rows = read_metrics(run)
    epochs = [r for r in rows if r.get("loss_weight/traj")]
    assert [float(r["loss_weight/traj"]) for r in epochs] == [1.0, 3.0]  # 1-based epoch 2 = index 1
    # checkpoints are chosen on val/loss_unweighted, the plain sum of the validation terms
    vals = [r for r in rows if r.get("val/loss_unweighted")]
    assert len(vals) == 2
    for r in vals:
        # experiment=demo's root term (loss.root_weight) counts, at weight 1, like the others
        parts = sum(float(r[f"val/{k}"]) for k in ("data", "geo", "foot", "traj", "rot", "root"))
        assert float(r["val/loss_unweighted"]) == pytest.approx(parts, rel=1e-5)
    assert float(vals[1]["val/loss"]) > float(vals[1]["val/loss_unweighted"])  # traj counts 3x there
    for term in ("data", "geo", "foot", "traj", "rot"):
        assert any(r.get(f"train/{term}") for r in rows), term
    assert any(r.get("val/recon_mpjpe_mm") for r in rows)
    ck = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert ck["hyper_parameters"]["cfg"]["model"]["latent_dim"] == 32
    assert any(k.startswith("ema.net.") for k in ck["state_dict"])
    import json

    info = json.loads((run / "run.json").read_text())
    assert info["dataset_fingerprint"] and info["git_commit"]


def _final_weights(run: Path) -> dict[str, torch.Tensor]:
    ck = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    return ck["state_dict"]


class Killed(RuntimeError):
    pass


class KillAfterEpoch(L.Callback):
    """Dies at the end of an epoch, after its checkpoint was written, like a killed job."""

    def __init__(self, epoch: int):
        self.epoch = epoch

    def on_train_epoch_end(self, trainer, pl_module):
        if trainer.current_epoch == self.epoch:
            raise Killed(f"killed after epoch {self.epoch}")


@pytest.mark.slow
def test_resume_is_exact(sam, tmp_path):
    straight = tmp_path / "straight"
    train(tiny_cfg(sam, straight, "trainer.max_epochs=3"))
    split = tmp_path / "split"
    with pytest.raises(Killed):
        train(tiny_cfg(sam, split, "trainer.max_epochs=3"), callbacks=[KillAfterEpoch(0)])
    train(tiny_cfg(sam, split, "trainer.max_epochs=3", "train.resume=last"))
    # nothing lost: the metrics of the killed part are still there, none twice
    epochs = [int(r["epoch"]) for r in read_metrics(split) if r.get("val/loss")]
    assert epochs == [0, 1, 2]
    a, b = _final_weights(straight), _final_weights(split)
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=1e-6, msg=k)


def test_resume_refuses_other_audio_width_and_other_model(sam, tmp_path):
    run = tmp_path / "run"
    train(tiny_cfg(sam, run, "trainer.max_epochs=1"))
    with pytest.raises(TrainingError, match="audio features"):
        train(tiny_cfg(sam, run, "train.resume=last", "data.feature_parts=[mfcc]"))
    with pytest.raises(TrainingError, match="latent_dim"):
        train(tiny_cfg(sam, run, "train.resume=last", "model.latent_dim=64", "model.num_heads=2"))


def test_nan_loss_names_step_and_clips(sam):
    cfg = compose([*TINY, f"data.root={sam}"])
    m = MotionDiffusionModule(cfg, audio_dim=4)

    class Broken(torch.nn.Module):
        def forward(self, x, t, audio, ssl, genre, drop=None):
            return x * float("nan")

    m.net = Broken()
    batch = {
        "motion": torch.zeros(2, 240, 300), "audio": torch.zeros(2, 240, 4), "ssl": torch.zeros(2, 240, 3),
        "genre": torch.zeros(2, dtype=torch.long), "id": ["0010", "0011"], "start": torch.zeros(2, dtype=torch.long),
    }
    with pytest.raises(FloatingPointError, match=r"global step 0.*0010.*0011"):
        m.training_step(batch, 0)


def _batch(b=2, t=240, audio_dim=4, genre=(1, 2)):
    g = torch.Generator().manual_seed(0)
    return {
        "motion": 0.1 * torch.randn(b, t, 300, generator=g), "audio": torch.randn(b, t, audio_dim, generator=g),
        "ssl": torch.randn(b, t, 3, generator=g), "genre": torch.tensor(genre[:b], dtype=torch.long),
        "id": [f"00{i}" for i in range(b)], "start": torch.zeros(b, dtype=torch.long),
    }


class SpyNet(torch.nn.Module):
    """A denoiser that records the genre and the drop mask of every call."""

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(()))
        self.calls: list[dict] = []

    def forward(self, x, t, audio, ssl, genre, drop=None):
        self.calls.append({"genre": genre.clone(), "t": t.clone(),
                           "drop": None if drop is None else sorted(k for k, v in drop.items() if v.all())})
        return x * self.w


def test_selection_quantity_is_the_same_across_the_schedule_switch(sam, monkeypatch):
    """val/loss changes when loss=paper raises traj and rot; val/loss_unweighted does not, and it
    counts a term that is off before the switch."""
    cfg = compose([*TINY, f"data.root={sam}", "loss=paper", "loss.weights.traj=0.0", "loss.root_weight=0"])
    m = MotionDiffusionModule(cfg, audio_dim=4).eval()
    assert m.selection_terms() == ("data", "geo", "foot", "traj", "rot")
    epoch = {"now": 4998}
    monkeypatch.setattr(MotionDiffusionModule, "current_epoch", property(lambda self: epoch["now"]))
    batch = _batch()
    with torch.no_grad():
        before, terms_before, w = m._losses(m.net, batch, train=False)
        assert w["traj"] == 0 and "traj" in terms_before  # computed for the selection sum
        epoch["now"] = 4999
        after, terms_after, w2 = m._losses(m.net, batch, train=False)
    assert w2["traj"] == 3 and w2["rot"] == 3
    assert not torch.isclose(before, after)  # val/loss jumps at the switch
    for k in m.selection_terms():
        torch.testing.assert_close(terms_before[k], terms_after[k])  # the unweighted terms do not
    # a term weighted 0 throughout is not in it
    off = MotionDiffusionModule(compose([*TINY, "loss.weights.foot=0.0", "loss.root_weight=0"]), audio_dim=4)
    assert off.selection_terms() == ("data", "geo", "traj", "rot")


def test_train_grid_share_draws_that_share_of_timesteps_from_the_samplers_grid(sam):
    """diffusion.train_grid_share=p: a share p of the training timesteps is one the sampler
    visits at diffusion.sample_steps (0, 333, 666, 999 at 4 of 1000), the rest uniform;
    validation's timesteps (fixed per clip) do not change."""
    grid = {0, 333, 666, 999}
    drawn = {}
    for share in (0.0, 0.5, 1.0):
        m = MotionDiffusionModule(compose([*TINY, f"data.root={sam}", "diffusion.sample_steps=4",
                                           f"diffusion.train_grid_share={share}"]), audio_dim=4)
        spy = m.net = SpyNet()
        torch.manual_seed(0)
        for _ in range(4):
            m._losses(m.net, _batch(b=100, t=24, genre=(1, 2) * 50), train=True)
        t = torch.cat([c["t"] for c in spy.calls])
        on = np.mean([int(x) in grid for x in t.tolist()])
        m._losses(m.net, _batch(b=50, t=24, genre=(1, 2) * 25), train=False)
        drawn[share] = (on, spy.calls[-1]["t"])
    assert drawn[1.0][0] == 1.0 and drawn[0.0][0] < 0.03  # uniform hits the grid 4 times in 1000
    assert 0.4 < drawn[0.5][0] < 0.6  # 400 draws: 0.5 +- 0.025 (1 sd)
    assert torch.equal(drawn[0.0][1], drawn[1.0][1])  # validation untouched
    # trained on the 4-step grid only, sampling in 3 steps warns once; in 4 (or 2: 0 and 999) not
    import warnings

    only = MotionDiffusionModule(compose([*TINY, "diffusion.sample_steps=4", "diffusion.train_grid_share=1.0"]),
                                 audio_dim=4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        only.generate(_batch(t=24), steps=4)
        only.generate(_batch(t=24), steps=2)
    with pytest.warns(UserWarning, match="trained only at the timesteps of 4-step sampling; 3 steps"):
        only.generate(_batch(t=24), steps=3)
    from mospa.config import ConfigError
    from mospa.config.validate import check_config
    with pytest.raises(ConfigError, match="diffusion.train_grid_share"):
        check_config(compose(["diffusion.train_grid_share=1.5"]))


def test_mask_genre_keeps_the_token_and_gives_every_clip_genre_0(sam):
    cfg = compose([*TINY, f"data.root={sam}", "ablation=no_genre"])
    m = MotionDiffusionModule(cfg, audio_dim=4)
    assert m.cfg.model.use_genre and m.net.__class__.__name__ == "MOSPADenoiser"  # the token stays
    spy = m.net = SpyNet()
    m._losses(m.net, _batch(), train=True)
    m.generate(_batch(), steps=2)
    assert spy.calls and all(c["genre"].tolist() == [0, 0] for c in spy.calls)
    plain = MotionDiffusionModule(compose([*TINY, f"data.root={sam}"]), audio_dim=4)
    spy = plain.net = SpyNet()
    plain._losses(plain.net, _batch(), train=True)
    assert spy.calls[0]["genre"].tolist() == [1, 2]
    with pytest.raises(ValueError, match="mask_genre"):  # a baseline does not read it: refused
        MotionDiffusionModule(compose([*TINY, "model=edge", "model.mask_genre=true"]), audio_dim=4)


def test_smooth_frames_is_scipys_gaussian_filter_and_every_sample_gets_it(sam):
    """diffusion.smooth_frames: scipy.ndimage.gaussian_filter1d (mode nearest) over frames, applied
    to what generate returns (the same start noise, then the filter); a negative width is refused."""
    from scipy.ndimage import gaussian_filter1d

    from mospa.config import ConfigError
    from mospa.config.validate import check_config
    from mospa.diffusion.samplers import smooth_frames

    x = torch.randn(2, 50, 7, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    for sigma in (0.7, 2.0, 9.0):
        ref = gaussian_filter1d(x.numpy(), sigma, axis=1, mode="nearest", truncate=4.0)
        assert np.allclose(smooth_frames(x, sigma).numpy(), ref, atol=1e-12), sigma
    assert smooth_frames(x, 0.0) is x and smooth_frames(x, None) is x
    jitter = torch.randn(1, 240, 3, generator=torch.Generator().manual_seed(4))
    acc = lambda m: (m[:, 2:] - 2 * m[:, 1:-1] + m[:, :-2]).abs().mean()  # noqa: E731
    assert acc(smooth_frames(jitter, 2.0)) < 0.05 * acc(jitter)
    base = [*TINY, f"data.root={sam}", "optim.use_ema=false"]
    plain = MotionDiffusionModule(compose(base), audio_dim=4).eval()
    smooth = MotionDiffusionModule(compose([*base, "diffusion.smooth_frames=2.0"]), audio_dim=4).eval()
    smooth.load_state_dict(plain.state_dict())
    a = plain.generate(_batch(), generator=torch.Generator().manual_seed(5), steps=2)
    b = smooth.generate(_batch(), generator=torch.Generator().manual_seed(5), steps=2)
    assert not torch.allclose(a, b)
    assert torch.allclose(b, smooth_frames(a, 2.0), atol=1e-5)
    with pytest.raises(ConfigError, match="diffusion.smooth_frames"):
        check_config(compose(["diffusion.smooth_frames=-1"]))


def test_output_lowpass_filters_the_denoisers_x0_in_training_and_in_sampling(sam):
    """model.output_lowpass: the MOSPA denoiser's output is scipy's gaussian_filter1d (mode
    nearest) of what the same weights give without it, so the training loss and every sampler
    step see a smooth x0; a negative sigma and noise prediction are refused, naming the key."""
    from scipy.ndimage import gaussian_filter1d

    from mospa.config import ConfigError
    from mospa.config.validate import check_config

    base = [*TINY, f"data.root={sam}", "optim.use_ema=false"]
    plain = MotionDiffusionModule(compose(base), audio_dim=4).eval()
    low = MotionDiffusionModule(compose([*base, "model.output_lowpass=1.5"]), audio_dim=4).eval()
    low.load_state_dict(plain.state_dict())
    assert low.net.output_lowpass == 1.5 and "output_lowpass=1.5" in repr(low.net)
    b = _batch()
    g = torch.Generator().manual_seed(6)
    x_t = torch.randn(b["motion"].shape, generator=g)
    t = torch.tensor([10, 700])
    args = (x_t, t, b["audio"], b["ssl"], b["genre"])
    ref = gaussian_filter1d(plain.net(*args).detach().double().numpy(), 1.5, axis=1, mode="nearest", truncate=4.0)
    out = low.net(*args).detach()
    assert np.allclose(out.double().numpy(), ref, atol=1e-5)
    assert not np.allclose(plain.net(*args).detach().numpy(), ref, atol=1e-3)  # the filter did something
    acc = lambda m: (m[:, 2:] - 2 * m[:, 1:-1] + m[:, :-2]).abs().mean()  # noqa: E731
    assert acc(out) < 0.5 * acc(plain.net(*args).detach())
    # The loss is computed on the filtered prediction: the same batch, noise and step give
    # another loss than the unfiltered network's.
    torch.manual_seed(7)
    la = plain._losses(plain.net, b, train=False)[0]
    torch.manual_seed(7)
    lb = low._losses(low.net, b, train=False)[0]
    assert torch.isfinite(lb) and not torch.isclose(la, lb)
    for bad, match in (("model.output_lowpass=-1", "model.output_lowpass"),
                       ("model.output_lowpass=nan", "model.output_lowpass")):
        with pytest.raises(ConfigError, match=match):
            check_config(compose([*base, bad]))
    with pytest.raises(ConfigError, match="diffusion.predict"):
        check_config(compose([*base, "model.output_lowpass=1.0", "diffusion.predict=eps"]))
    check_config(compose([*base, "model.output_lowpass=1.5"]))

def test_condition_tokens_off_trains_a_motion_only_denoiser_from_config(sam):
    """model.condition_tokens=false reaches the MOSPA denoiser: the same parameters as the full
    layout (its state dict loads into it), attention over T tokens, a finite training loss whose
    gradient reaches every condition embedder; without every condition in add_to_motion the
    build is refused, naming the key."""
    base = [*TINY, f"data.root={sam}", "optim.use_ema=false", "model.add_to_motion=[time,genre,ssl,audio]"]
    full = MotionDiffusionModule(compose(base), audio_dim=4)
    lean = MotionDiffusionModule(compose([*base, "model.condition_tokens=false"]), audio_dim=4)
    assert full.net.condition_tokens and not lean.net.condition_tokens
    lean.load_state_dict(full.state_dict())
    assert "motion only" in repr(lean.net)
    b = _batch()
    n = b["motion"].shape[1]
    assert lean.net.num_tokens(n) == n and full.net.num_tokens(n) > 2 * n
    torch.manual_seed(3)
    loss = lean._losses(lean.net, b)[0]
    loss.backward()
    assert torch.isfinite(loss)
    for name in ("audio_embed", "ssl_embed", "genre_embed", "time_embed"):
        grads = [p.grad for p in getattr(lean.net, name).parameters()]
        assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0, name
    with pytest.raises(ValueError, match=r"add_to_motion=\['time', 'audio'\] lacks \['ssl', 'genre'\]"):
        MotionDiffusionModule(compose([*base, "model.condition_tokens=false", "model.add_to_motion=[time,audio]"]),
                              audio_dim=4)


def test_guidance_drops_only_what_training_dropped(sam):
    # the release drops audio only (p = 0.1): the unconditional pass drops audio, not SSL or genre
    m = MotionDiffusionModule(compose([*TINY, f"data.root={sam}", "optim.use_ema=false"]), audio_dim=4)
    spy = m.net = SpyNet()
    m.generate(_batch(), steps=2, guidance=2.0)
    assert [c["drop"] for c in spy.calls] == [["audio"], None] * 2  # unconditional, conditional per step
    # EDGE-style whole-condition dropout: all three
    together = MotionDiffusionModule(compose([*TINY, "diffusion.cond_drop_together=true", "optim.use_ema=false"]),
                                     audio_dim=4)
    spy = together.net = SpyNet()
    together.generate(_batch(), steps=1, guidance=2.0)
    assert spy.calls[0]["drop"] == ["audio", "genre", "ssl"]
    # nothing dropped in training: guidance is refused, naming the keys to set
    never = compose([*TINY, "diffusion.cond_drop={audio: 0.0, ssl: 0.0, genre: 0.0}", "optim.use_ema=false"])
    n = MotionDiffusionModule(never, audio_dim=4)
    n.net = SpyNet()
    with pytest.raises(ValueError, match=r"diffusion\.cond_drop\.audio"):
        n.generate(_batch(), steps=1, guidance=2.0)
    assert n.generate(_batch(), steps=1, guidance=1.0).shape == (2, 240, 300)  # no guidance: fine
    # diffusion.guidance_drop=[ssl]: the unconditional pass drops the SSL alone (audio heard in both)
    ssl_only = MotionDiffusionModule(compose([*TINY, "diffusion.cond_drop={audio: 0.1, ssl: 0.25, genre: 0.0}",
                                              "diffusion.guidance_drop=[ssl]", "optim.use_ema=false"]), audio_dim=4)
    spy = ssl_only.net = SpyNet()
    ssl_only.generate(_batch(), steps=2, guidance=2.0)
    assert [c["drop"] for c in spy.calls] == [["ssl"], None] * 2
    from mospa.config import ConfigError
    from mospa.config.validate import check_config

    with pytest.raises(ConfigError, match="diffusion.guidance_drop"):
        check_config(compose([*TINY, "diffusion.guidance_drop=ssl"]))
    # the baselines' sampler arguments follow the same rule
    from mospa.baselines.base import BaselineModule
    from mospa.training.losses import LOSS_TERMS

    class Tiny(BaselineModule):
        TERMS = LOSS_TERMS

        def build(self):
            self.net["denoiser"] = torch.nn.Linear(1, 1)

    assert Tiny(compose(TINY), audio_dim=4).sample_kwargs(guidance=2.0)["guidance_keys"] == ("audio",)
    with pytest.raises(ValueError, match="never trained"):
        Tiny(never, audio_dim=4).sample_kwargs(guidance=2.0)


def test_mirror_symmetric_denoiser_is_left_right_equivariant_in_training_and_sampling():
    """model.mirror_symmetric: the prediction for the mirrored input and conditions is the mirror
    of the prediction (checked against mirror_vector, ear swap and SSL x -> -x applied by hand),
    the plain denoiser is not, the drop masks reach both halves, and the training loss runs
    through the symmetric prediction."""
    from mospa.config import ConfigError
    from mospa.config.validate import check_config
    from mospa.data.mirror import mirror_audio_features, mirror_ssl
    from mospa.data.motion import mirror_vector

    torch.manual_seed(0)
    sym = MotionDiffusionModule(compose([*TINY, "model.mirror_symmetric=true", "optim.use_ema=false"]), audio_dim=4)
    plain = MotionDiffusionModule(compose([*TINY, "optim.use_ema=false"]), audio_dim=4)
    plain.net.load_state_dict(sym.net.state_dict())
    for m in (sym, plain):  # a normalised space whose mean is not mirror-symmetric
        m.motion_mean.copy_(0.3 * torch.randn(300, generator=torch.Generator().manual_seed(1)))
        m.motion_std.copy_(0.5 + torch.rand(300, generator=torch.Generator().manual_seed(2)))
    b = _batch(t=24)
    x, t = torch.randn(2, 24, 300), torch.tensor([5, 900])
    cond = {k: b[k] for k in ("audio", "ssl", "genre")}
    mcond = {"audio": mirror_audio_features(cond["audio"]), "ssl": mirror_ssl(cond["ssl"]), "genre": cond["genre"]}

    def mirrored(m, v):  # mirror in metres, by hand
        return m.normalize(torch.as_tensor(mirror_vector(m.denormalize(v))))

    with torch.no_grad():
        for m, equivariant in ((sym, True), (plain, False)):
            fn = m.model_fn(m.net)
            out, out_m = fn(x, t, cond), fn(mirrored(m, x), t, mcond)
            close = torch.allclose(out_m, mirrored(m, out), atol=1e-4)
            assert close == equivariant, m.cfg.model.get("mirror_symmetric")
        # drop masks reach both halves: a dropped SSL gives the prediction without it
        fn = sym.model_fn(sym.net)
        drop = {"ssl": torch.tensor([True, False])}
        out = fn(x, t, cond, drop)
        assert torch.allclose(out[0], fn(x, t, {**cond, "ssl": torch.randn(2, 24, 3)}, drop)[0], atol=1e-5)
    # training: the loss is taken on the symmetric prediction (a spy sees the batch of 2B)
    spy = SpyNet()
    total, _, _ = sym._losses(spy, {**b, "motion": 0.1 * torch.randn(2, 24, 300)}, train=True)
    assert len(spy.calls) == 1 and spy.calls[0]["t"].shape == (4,)
    total, _, _ = sym._losses(sym.net, {**b, "motion": 0.1 * torch.randn(2, 24, 300)}, train=True)
    total.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in sym.net.parameters() if p.requires_grad)
    with pytest.raises(ConfigError, match="mirror_symmetric"):
        check_config(compose([*TINY, "model.mirror_symmetric=true", "diffusion.predict=eps"]))


def test_paper_samples_and_validates_with_the_raw_weights(sam):
    sizes = [t for t in TINY if t.startswith("model.")]
    m = MotionDiffusionModule(compose(["experiment=paper", *sizes]), audio_dim=4)
    assert m.sampling_net() is m.net and isinstance(m.ema.net, type(m.net))  # the EMA is kept, unused
    ema = MotionDiffusionModule(compose(["experiment=paper", "optim=paper_ema", *sizes]), audio_dim=4)
    assert ema.sampling_net() is ema.ema.net


def test_mospa_run_scores_the_checkpoint_the_config_names(tmp_path, monkeypatch):
    """experiment=paper scores last.ckpt (the release's fixed late checkpoint), otherwise the best
    by train.monitor; run.json says which and why."""
    import json

    import mospa.evaluation.protocol as E

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    for name in ("best-0003.ckpt", "last.ckpt"):
        (run / "checkpoints" / name).write_text("x")
    (run / "run.json").write_text(json.dumps({"model": "mospa"}))
    loaded = []

    class DM:
        def __init__(self, *a, **k):
            pass

        def prepare_data(self):
            pass

        def setup(self, stage):
            pass

    # the eval protocol imports these at its top: patched where it looks them up
    monkeypatch.setattr(E, "SAMDataModule", DM)
    monkeypatch.setattr(E, "train", lambda cfg, datamodule=None: run)
    monkeypatch.setattr(E, "load_checkpoint", lambda p, **kw: loaded.append(Path(p).name) or object())
    monkeypatch.setattr(E, "ensure_evaluator", lambda cfg, dm: (None, None))
    monkeypatch.setattr(E, "evaluate", lambda *a, **k: {"rows": []})
    monkeypatch.setattr(E, "_table_markdown", lambda result: "")
    assert E.run_command(["experiment=paper", "logger.wandb.enabled=false"]) == 0
    info = json.loads((run / "run.json").read_text())
    assert loaded == ["last.ckpt"] and info["model"] == "mospa"
    assert info["scored_checkpoint"]["path"] == "checkpoints/last.ckpt" and "release" in info["scored_checkpoint"]["why"]
    assert E.run_command(["logger.wandb.enabled=false"]) == 0
    info = json.loads((run / "run.json").read_text())
    assert loaded[-1] == "best-0003.ckpt" and "val/loss_unweighted" in info["scored_checkpoint"]["why"]
    with pytest.raises(E.EvaluationError, match="score_checkpoint"):
        E.run_command(["run.score_checkpoint=first"])


@pytest.fixture(scope="module")
def trained(sam, tmp_path_factory):
    run = tmp_path_factory.mktemp("trained")
    train(tiny_cfg(sam, run, "trainer.max_epochs=1"))
    return run / "checkpoints" / "last.ckpt"


def _mospa(*args, cwd=None):
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-m", "mospa.cli", *args], capture_output=True, text=True, env=env, cwd=cwd)


def test_sample_short_and_long_clips(trained, tmp_path):
    from mospa.cli import main

    sr = 30720
    t = np.arange(int(3 * sr)) / sr
    y = (0.3 * np.sin(2 * np.pi * 330 * t)).astype(np.float32)
    sf.write(tmp_path / "l.wav", y, sr)
    sf.write(tmp_path / "r.wav", 0.3 * y, sr)
    assert main(["sample", "--ckpt", str(trained), "--left", str(tmp_path / "l.wav"), "--right", str(tmp_path / "r.wav"),
                 "--source", "1,0,1", "--genre", "sensitive", "--steps", "2", "--out", str(tmp_path / "a.npz")]) == 0
    z = np.load(tmp_path / "a.npz")
    assert z["motion"].shape == (90, 300) and z["poses"].shape == (90, 55, 3) and z["joints"].shape == (90, 25, 3)
    assert int(z["genre"]) == 2 and np.isfinite(z["motion"]).all()
    np.testing.assert_allclose(z["sound_source"], np.tile([1, 0, 1], (90, 1)))
    assert (tmp_path / "a.config.yaml").is_file()
    # 11 s at 44.1 kHz stereo: resampled, windowed with overlap, 330 frames
    t = np.arange(int(11 * 44100)) / 44100
    y = (0.3 * np.sin(2 * np.pi * 330 * t)).astype(np.float32)
    sf.write(tmp_path / "st.wav", np.stack([y, 0.5 * y], 1), 44100)
    np.save(tmp_path / "ssl.npy", np.linspace([-1, 0, 1], [1, 0, 1], 7).astype(np.float32))
    assert main(["sample", "--ckpt", str(trained), "--stereo", str(tmp_path / "st.wav"), "--source-file",
                 str(tmp_path / "ssl.npy"), "--steps", "2", "--out", str(tmp_path / "b.npz")]) == 0
    z = np.load(tmp_path / "b.npz")
    assert z["motion"].shape == (330, 300)
    assert z["sound_source"][0, 0] == pytest.approx(-1) and z["sound_source"][-1, 0] == pytest.approx(1, abs=0.02)


def test_sample_folder_mode(trained, tmp_path):
    from mospa.cli import main

    sr = 30720
    clips = tmp_path / "clips"
    clips.mkdir()
    t = np.arange(int(2 * sr)) / sr
    for name, f in (("a", 300.0), ("b", 500.0)):
        y = (0.2 * np.sin(2 * np.pi * f * t)).astype(np.float32)
        sf.write(clips / f"{name}_l.wav", y, sr)
        sf.write(clips / f"{name}_r.wav", 0.5 * y, sr)
    np.save(clips / "b_ssl.npy", np.tile([[-1.0, 0.0, 0.5]], (4, 1)).astype(np.float32))
    out = tmp_path / "out"
    assert main(["sample", "--ckpt", str(trained), "--input-dir", str(clips), "--steps", "2", "--out", str(out)]) != 0
    assert main(["sample", "--ckpt", str(trained), "--input-dir", str(clips), "--source", "0,0,2", "--steps", "2",
                 "--out", str(out)]) == 0
    a, b = np.load(out / "a.npz"), np.load(out / "b.npz")
    assert a["motion"].shape == b["motion"].shape == (60, 300)
    np.testing.assert_allclose(a["sound_source"][0], [0, 0, 2])
    assert (out / "config.yaml").is_file()


def fed_track_matches_the_generated_root(z, hop: int) -> None:
    """The npz's fed local track, hop by hop, against the source seen from the root of the
    last frame generated before the hop: R^T (s - p), R from the root's axis-angle (scipy), p the
    root joint."""
    from scipy.spatial.transform import Rotation

    joints, poses, fed, world = z["joints"].astype(np.float64), z["poses"].astype(np.float64), z["ssl_fed"], z["source_world"]
    frames = len(joints)
    assert fed.shape == world.shape == (frames, 3)
    checked = 0
    for h in range(hop, frames, hop):
        rot = Rotation.from_rotvec(poses[h - 1, 0]).as_matrix()
        n = min(hop, frames - h)
        ref = (world[h:h + n] - joints[h - 1, 0]) @ rot
        np.testing.assert_allclose(fed[h:h + n], ref, atol=2e-4)
        checked += n
    assert checked == frames - hop


def test_sample_with_a_source_in_the_world(trained, tmp_path):
    from mospa.cli import main

    sr = 30720
    t = np.arange(int(3 * sr)) / sr
    y = (0.3 * np.sin(2 * np.pi * 330 * t)).astype(np.float32)
    sf.write(tmp_path / "st.wav", np.stack([y, 0.5 * y], 1), sr)
    base = ["sample", "--ckpt", str(trained), "--stereo", str(tmp_path / "st.wav"), "--steps", "2"]
    assert main([*base, "--source-world", "2,1.2,0.5", "--hop", "20", "--out", str(tmp_path / "w.npz")]) == 0
    z = np.load(tmp_path / "w.npz")
    assert z["motion"].shape == (90, 300) and int(z["hop"]) == 20
    np.testing.assert_allclose(z["source_world"], np.tile([2, 1.2, 0.5], (90, 1)), atol=1e-6)
    fed_track_matches_the_generated_root(z, 20)
    # a moving source: its path resampled to the clip, each frame fed its own world position
    np.save(tmp_path / "path.npy", np.linspace([-2, 1, 1], [2, 1, 1], 5).astype(np.float32))
    assert main([*base, "--source-path", str(tmp_path / "path.npy"), "--refresh", "--out", str(tmp_path / "p.npz")]) == 0
    z = np.load(tmp_path / "p.npz")
    np.testing.assert_allclose(z["source_world"][[0, -1]], [[-2, 1, 1], [2, 1, 1]], atol=1e-5)
    assert int(z["hop"]) == 30 and np.isfinite(z["sound_source"]).all()


def test_world_source_errors(trained, tmp_path, capsys):
    from mospa.cli import main

    sr = 30720
    sf.write(tmp_path / "m.wav", np.zeros((sr, 2), np.float32), sr)
    base = ["sample", "--ckpt", str(trained), "--stereo", str(tmp_path / "m.wav"), "--out", str(tmp_path / "o.npz")]
    cases = [
        (["--source-world", "1,2"], "--source-world must be three finite numbers"),
        (["--source", "0,0,1", "--source-world", "1,1,1"], "give one source, not --source and --source-world"),
        (["--source", "0,0,1", "--hop", "10"], "--hop sets the closed loop"),
        (["--source-world", "1,1,1", "--hop", "0"], "--hop=0: choose 1..240"),
        (["--source-world", "1,1,1", "--hop", "10", "--context", "235"], "--context=235"),
        (["--source-path", str(tmp_path / "nope.npy")], "--source-path"),
    ]
    for extra, message in cases:
        assert main([*base, *extra]) != 0, extra
        assert message in capsys.readouterr().err, extra
    assert not (tmp_path / "o.npz").exists()


def test_sample_errors(trained, tmp_path, capsys):
    from mospa.cli import main

    sr = 30720
    y = np.zeros(sr, np.float32)
    sf.write(tmp_path / "m.wav", y, sr)
    base = ["sample", "--ckpt", str(trained), "--source", "0,0,1", "--out", str(tmp_path / "o.npz")]
    assert main([*base, "--left", str(tmp_path / "m.wav"), "--right", str(tmp_path / "m.wav"), "--genre", "happy"]) != 0
    assert "unknown genre 'happy'" in capsys.readouterr().err
    assert main([*base, "--stereo", str(tmp_path / "m.wav")]) != 0
    assert "m.wav" in capsys.readouterr().err
    assert main([*base, "--left", str(tmp_path / "nope.wav"), "--right", str(tmp_path / "m.wav")]) != 0
    assert "nope.wav" in capsys.readouterr().err
    bad = tmp_path / "bad.ckpt"
    torch.save({"state_dict": {}}, bad)
    assert main(["sample", "--ckpt", str(bad), "--stereo", str(tmp_path / "m.wav"), "--source", "0,0,1",
                 "--out", str(tmp_path / "o.npz")]) != 0
    assert "no saved mospa config" in capsys.readouterr().err


@pytest.mark.slow
def test_ddp_two_cpu_processes(sam, tmp_path):
    """trainer.strategy=ddp with two gloo processes: one run folder, one checkpoint, synced loss."""
    run = tmp_path / "ddp"
    args = ["train", *TINY, f"data.root={sam}", f"run.dir={run}", "trainer=ddp_sim", "trainer.max_epochs=1",
            "logger.wandb.enabled=false"]
    r = _mospa(*args, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ddp"]  # no second run folder
    assert [p.name for p in (run / "checkpoints").glob("last*.ckpt")] == ["last.ckpt"]
    import json

    assert json.loads((run / "run.json").read_text())["world_size"] == 2
    logged = [float(r["val/loss"]) for r in read_metrics(run) if r.get("val/loss")]
    assert len(logged) == 1
    # The logged val loss (two processes, one val clip each, synced) equals the val loss of the
    # same weights over both clips in one process.
    import lightning as L

    from mospa.data.datamodule import SAMDataModule
    from mospa.generation.sample import load_checkpoint

    module = load_checkpoint(run / "checkpoints" / "last.ckpt")
    module.cfg.train.sample_clips = 0
    cfg = tiny_cfg(sam, tmp_path / "single")
    dm = SAMDataModule(cfg.data, cfg.body, progress=False)
    res = L.Trainer(accelerator="cpu", devices=1, logger=False, enable_progress_bar=False).validate(module, dm, verbose=False)
    assert res[0]["val/loss"] == pytest.approx(logged[0], rel=1e-5)


def test_root_from_velocity_integrates_the_root_velocity():
    from mospa.training.module import root_from_velocity

    g = torch.Generator().manual_seed(0)
    motion = torch.randn(2, 10, 300, generator=g)
    out = root_from_velocity(motion)
    want = motion[:, :1, 0:3] + torch.cat([torch.zeros(2, 1, 3), torch.cumsum(motion[:, :-1, 225:228], dim=1)], dim=1)
    torch.testing.assert_close(out[..., 0:3], want)
    torch.testing.assert_close(out[..., 3:], motion[..., 3:])
    # a root path rebuilt from its own velocities comes back exactly
    path = torch.cumsum(torch.randn(1, 10, 3, generator=g) * 0.01, dim=1)
    m = torch.zeros(1, 10, 300)
    m[..., 0:3] = path
    m[:, :-1, 225:228] = path[:, 1:] - path[:, :-1]
    torch.testing.assert_close(root_from_velocity(m)[..., 0:3], path)
    with pytest.raises(ValueError, match="root_from"):
        MotionDiffusionModule(compose(["experiment=demo", "model.root_from=jumps"]), audio_dim=8)


def test_root_weight_adds_the_root_term_for_mospa_only():
    """loss.root_weight: MOSPA's total gains w * root (the term of mospa.training.losses, checked by
    recomputing it) and val/loss_unweighted counts it; EDGE, sharing the config, ignores it."""
    from mospa.training.losses import compute_losses
    from mospa.training.registry import build_module

    cfg = compose([*TINY, "loss.root_weight=10.0"])
    m = MotionDiffusionModule(cfg, audio_dim=4).eval()
    assert m.loss_weights(0)["root"] == 10.0
    assert m.selection_terms()[-1] == "root"
    plain = MotionDiffusionModule(compose([*TINY, "loss.root_weight=0"]), audio_dim=4).eval()
    assert plain.loss_weights(0)["root"] == 0.0 and "root" not in plain.selection_terms()
    plain.load_state_dict(m.state_dict())
    batch = _batch()
    with torch.no_grad():
        with_root, terms, _ = m._losses(m.net, batch, train=False)
        without, _, _ = plain._losses(plain.net, batch, train=False)
    torch.testing.assert_close(with_root - without, 10.0 * terms["root"])
    assert float(terms["root"]) > 0
    edge = build_module(compose(["model=edge", *[o for o in TINY if not o.startswith("model.")], "loss.root_weight=10.0"]), audio_dim=4)
    assert "root" not in {k for k, v in edge.loss_weights(0).items() if v}
