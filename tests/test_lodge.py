"""LODGE baseline: beats, primitives, mirroring, style mapping, cue sampling, both stages."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.ndimage import gaussian_filter1d
from scipy.signal import argrelmin

from mospa.baselines import lodge as L


class FakeRep:
    """The 157-d EDGE layout (independent of mospa.baselines.representation)."""

    dim = 157
    contacts = slice(0, 4)
    root = slice(4, 7)
    rot = slice(7, 157)
    contact_joints = (7, 8, 10, 11)


REP = FakeRep()


# ---------------------------------------------------------------------- beats
def _speed_curve(n=239, seed=0):
    rng = np.random.default_rng(seed)
    i = np.arange(n)
    return 1.0 + 0.5 * np.sin(2 * np.pi * i / 27.0) + 0.3 * np.sin(2 * np.pi * i / 11.0) + 0.05 * rng.standard_normal(n)


@pytest.mark.parametrize("sigma", [5.0, 2.0, 12.0])
def test_gaussian_smooth_matches_scipy(sigma):
    s = _speed_curve()
    ours = L.gaussian_smooth(torch.from_numpy(s), sigma).numpy()
    np.testing.assert_allclose(ours, gaussian_filter1d(s, sigma), rtol=1e-10, atol=1e-12)
    short = s[:15]  # radius (20) longer than the signal: the reflection repeats
    np.testing.assert_allclose(L.gaussian_smooth(torch.from_numpy(short), 5.0).numpy(),
                               gaussian_filter1d(short, 5.0), rtol=1e-10, atol=1e-12)


def test_motion_beats_match_scipy_and_drop_the_margins():
    s = _speed_curve()
    ref = argrelmin(gaussian_filter1d(s, 5.0))[0]
    assert len(ref) >= 4
    got = L.motion_beats(torch.from_numpy(s), sigma=5.0, margin=0, length=240)
    assert got == [int(b) for b in ref if b <= 240]
    kept = L.motion_beats(torch.from_numpy(s), sigma=5.0, margin=12, length=240)
    assert kept == [int(b) for b in ref if 12 <= b <= 228]
    # a minimum planted near each end is found without the margin, dropped with it
    c = np.ones(239)
    for m in (6, 120, 233):
        c -= 0.8 * np.exp(-0.5 * ((np.arange(239) - m) / 2.0) ** 2)
    assert L.motion_beats(torch.from_numpy(c), sigma=1.0, margin=0) == [6, 120, 233]
    assert L.motion_beats(torch.from_numpy(c), sigma=1.0, margin=12) == [120]


def test_select_beats_subsamples_and_fills():
    assert L.select_beats([20, 40, 60, 80, 100, 120, 140, 160], 4, 240) == [20, 60, 100, 140]
    # fewer beats than slots: midpoints of the widest gap between the anchors 8, beats, 232
    # ([8, 100, 232] -> 166 into the 132-frame gap -> 54 into the 92-frame gap)
    assert L.select_beats([100], 3, 240, window=8) == [54, 100, 166]
    # no beats: 120 first, then the first of the two equal 112-frame gaps
    assert L.select_beats([], 2, 240, window=8) == [64, 120]


def test_beat_centres_from_joints_follow_speed_minima():
    t = 240
    phase = np.cumsum(_speed_curve(t - 1))
    x = np.concatenate([[0.0], phase]) * 0.01
    joints = torch.zeros(1, t, 25, 3, dtype=torch.float64)
    joints[0, :, :, 0] = torch.from_numpy(x)[:, None]
    c = L.beat_centres(joints, 4, sigma=5.0, margin=12, window=8)
    ref = [int(b) for b in argrelmin(gaussian_filter1d(_speed_curve(t - 1), 5.0))[0] if 12 <= b <= 228]
    assert c.tolist()[0] == L.select_beats(ref, 4, t, 8)


# ---------------------------------------------------------------------- primitives
def test_primitive_extraction_windows_and_relative_root():
    b, t, d = 2, 40, 157
    x = torch.randn(b, t, d, dtype=torch.float64)
    centres = torch.tensor([[12, 20], [16, 26]])
    starts = L.primitive_starts(centres, t, 8)
    assert starts.tolist() == [[0, 8, 16, 32], [0, 12, 22, 32]]
    prims = L.extract_primitives(x, starts, REP, 8)
    assert prims.shape == (b, 4 * 8, d)
    for i in range(b):
        for p, s in enumerate(starts[i].tolist()):
            w = prims[i, p * 8:(p + 1) * 8]
            ref = x[i, s:s + 8]
            keep = [c for c in range(d) if c not in (4, 6)]
            torch.testing.assert_close(w[:, keep], ref[:, keep])
            torch.testing.assert_close(w[:, [4, 6]], ref[:, [4, 6]] - ref[:1, [4, 6]])
            assert torch.all(w[0, [4, 6]] == 0)
    pos = L.position_channel(starts, t, 8)
    assert pos.shape == (b, 32, 1) and float(pos.abs().max()) <= 1
    assert torch.equal(L.read_positions(pos, t, 8), starts + 4)


# ---------------------------------------------------------------------- mirror
def test_mirror_is_an_involution_and_matches_mirrored_fk():
    from mospa.body.rotations import axis_angle_to_6d
    from mospa.body.skeleton import Skeleton
    from mospa.evaluation.metrics import mirror_joints

    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 5, 157, generator=g, dtype=torch.float64)
    x[..., REP.rot] = axis_angle_to_6d(0.6 * torch.randn(3, 5, 25, 3, generator=g, dtype=torch.float64)).flatten(-2)
    m = L.mirror_representation(x, REP)
    torch.testing.assert_close(L.mirror_representation(m, REP), x)
    assert not torch.allclose(m, x)
    # contacts of (left_ankle, right_ankle, left_foot, right_foot) swap pairwise
    torch.testing.assert_close(m[..., :4], x[..., [1, 0, 3, 2]])
    sk = Skeleton.default()
    fk = lambda v: sk.fk_6d(v[..., REP.rot].unflatten(-1, (25, 6)), v[..., REP.root])
    torch.testing.assert_close(fk(m), mirror_joints(fk(x)), atol=1e-10, rtol=0)


# ---------------------------------------------------------------------- style mapping
def test_style_mapping_gives_a_token_per_genre():
    torch.manual_seed(0)
    sm = L.StyleMapping(noise_dim=16, latent_dim=8, num_genres=3, hidden=12)
    noise = torch.randn(1, 16).expand(3, 16)
    tok = sm(noise, torch.tensor([0, 1, 2]))
    assert tok.shape == (3, 1, 8)
    assert not torch.allclose(tok[0], tok[1]) and not torch.allclose(tok[1], tok[2])
    again = sm(noise[:1], torch.tensor([1]))
    torch.testing.assert_close(again[0], tok[1])
    assert not torch.allclose(sm(torch.randn(1, 16), torch.tensor([1])), again)


# ---------------------------------------------------------------------- cues
def _cue_setup(t=64, k=2):
    g = torch.Generator().manual_seed(1)
    prims = torch.rand((1, (k + 2) * 8, 157), generator=g) * 2 - 1
    centres = torch.tensor([[20, 44]])
    values, hard, soft = L.build_cues(prims, centres, REP, t, window=8, hard=4, mirror=True)
    return prims, values, hard, soft


def test_cue_layout():
    prims, values, hard, soft = _cue_setup()
    ch = L.cue_channel_mask(REP)
    assert hard[0, :4].all(dim=0).equal(ch) and hard[0, -4:].all(dim=0).equal(ch)
    assert not hard[0, 4:-4].any()
    torch.testing.assert_close(values[0, :4], prims[0, :4])
    torch.testing.assert_close(values[0, -4:], prims[0, -4:])
    # beat primitives at their centres
    torch.testing.assert_close(values[0, 16:24], prims[0, 8:16])
    torch.testing.assert_close(values[0, 40:48], prims[0, 16:24])
    assert soft[0, 16:24].all(dim=0).equal(ch)
    # a mirrored copy in the wide gap 24..40 (16 frames = 8 + 2 * 4)
    torch.testing.assert_close(values[0, 28:36], L.mirror_representation(prims[0, 8:16], REP))
    assert soft[0, 28:36, 7:].all() and not soft[0, :, 4].any() and not soft[0, :, 6].any()
    assert not (soft & hard).any()


def test_local_sampler_hard_cue_exact_and_soft_cue_only_while_t_above_50():
    from mospa.diffusion import GaussianDiffusion
    from mospa.diffusion.samplers import sample

    t = 64
    prims, values, hard, soft = _cue_setup(t)
    values = values * 1e3  # far from anything the fake model produces
    diff = GaussianDiffusion.from_schedule("cosine", 1000)
    seen = []

    def model_fn(x, ts, cond, drop_mask=None):
        seen.append((int(ts[0]), x.clone()))
        return torch.zeros_like(x)

    cb = L.CueCallback(diff, values, hard, soft, soft=1.0, soft_until=50, generator=torch.Generator().manual_seed(0))
    out = sample(diff, model_fn, (1, t, 157), steps=40, sampler="ddim", eta=0.0, step_callback=cb,
                 generator=torch.Generator().manual_seed(0))
    assert torch.equal(out[hard], values[hard])
    above = sum(1 for ts, _ in seen if ts > 50)
    assert 0 < above < len(seen)
    # with x0 = 0 and eta = 0 a DDIM step only rescales x: x' = sqrt((1 - abar') / (1 - abar)) x,
    # so the soft entries of the next model input show whether the cue was written before it
    abar = torch.as_tensor(diff.alphas_cumprod, dtype=torch.float64)
    applied = 0
    for (t0, x0), (t1, x1) in zip(seen[:-1], seen[1:]):
        kept = x0[soft].double() * torch.sqrt((1 - abar[t1]) / (1 - abar[t0]))
        if t1 > 50:
            assert not torch.allclose(x1[soft].double(), kept, rtol=2e-3, atol=1e-3), t1
            z = (x1[soft].double() - abar[t1].sqrt() * values[soft].double()) / (1 - abar[t1]).sqrt()
            assert z.abs().max() < 6 and abs(float(z.std()) - 1) < 0.1, t1
            applied += 1
        else:
            torch.testing.assert_close(x1[soft].double(), kept, rtol=2e-3, atol=1e-3)
    applied += int(seen[0][0] > 50)
    assert applied == above
    # called directly: t = 51 replaces the soft entries, t = 50 leaves them
    z = torch.zeros(1, t, 157)
    assert not torch.equal(cb(z, 0, torch.tensor([51]))[soft], z[soft])
    assert torch.equal(cb(z, 0, torch.tensor([50]))[soft], z[soft])


def test_hinge_losses():
    real, fake = torch.tensor([2.0, 0.5]), torch.tensor([-2.0, 0.0])
    assert float(L.hinge_d_loss(real, fake)) == pytest.approx((0 + 0.5) / 2 + (0 + 1) / 2)
    assert float(L.hinge_g_loss(fake)) == pytest.approx(1.0)


# ---------------------------------------------------------------------- the module
TINY_LODGE = [
    "model=lodge", "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64",
    "model.lodge.style_noise_dim=16", "model.lodge.num_primitives=3", "diffusion.sample_steps=3",
    "trainer.max_epochs=2",
]


def _synthetic_batch(module, b=2, t=240, audio_dim=10, seed=0):
    from mospa.body.rotations import axis_angle_to_6d
    from mospa.data.motion import vector_from_rot6d

    g = torch.Generator().manual_seed(seed)
    tt = torch.arange(t).float() / 30
    aa = 0.3 * torch.sin(2 * math.pi * 1.3 * tt[None, :, None, None] + torch.rand(b, 1, 25, 3, generator=g) * 6)
    root = torch.stack([0.1 * torch.sin(tt), 0.9 + 0.02 * torch.sin(5 * tt), 0.05 * tt], -1)[None].expand(b, -1, -1)
    motion = vector_from_rot6d(axis_angle_to_6d(aa), root, module.skeleton)
    return {"motion": motion, "audio": torch.randn(b, t, audio_dim, generator=g),
            "ssl": torch.randn(b, t, 3, generator=g), "genre": torch.arange(b) % 3,
            "id": [f"c{i}" for i in range(b)], "start": torch.zeros(b, dtype=torch.long)}


@pytest.fixture(scope="module")
def tiny_module():
    from mospa.baselines.lodge import LODGEModule
    from mospa.config import compose

    torch.manual_seed(0)
    m = LODGEModule(compose(TINY_LODGE), audio_dim=10)
    batch = _synthetic_batch(m)
    m.prepare_from_data(batch["motion"])
    return m, batch


def test_module_stages_terms_and_shapes(tiny_module):
    m, batch = tiny_module
    assert m.STAGES == ("global", "local")
    assert m.stage_at(0) == "global" and m.stage_at(1) == "local"
    x0, starts = m.global_target(m.raw_motion(batch))
    assert x0.shape == (2, 5 * 8, 158) and starts.shape == (2, 5)
    assert float(x0.abs().max()) <= 1.0 + 1e-5
    g = m.stage_losses("global", batch, train=True)
    assert set(g) == {"global_simple", "global_velocity", "global_fk", "global_foot"}
    loc = m.stage_losses("local", batch, train=True)
    assert set(loc) == {"local_simple", "local_velocity", "local_fk", "local_foot"}
    assert all(torch.isfinite(v) for v in [*g.values(), *loc.values()])
    v1, v2 = m.stage_losses("local", batch, train=False), m.stage_losses("local", batch, train=False)
    assert all(torch.equal(v1[k], v2[k]) for k in v1)  # validation draws are fixed per clip
    assert {id(p) for p in m.stage_parameters("global")}.isdisjoint({id(p) for p in m.stage_parameters("local")})


@pytest.mark.parametrize("stage", ["global", "local"])
def test_loss_decreases_per_stage(stage):
    from mospa.baselines.lodge import LODGEModule
    from mospa.config import compose

    torch.manual_seed(0)
    m = LODGEModule(compose(TINY_LODGE + ["model.dropout=0.0", "diffusion.cond_drop={audio: 0.0, ssl: 0.0, genre: 0.0}"]), audio_dim=10)
    batch = _synthetic_batch(m, b=2)
    m.prepare_from_data(batch["motion"])
    opt = torch.optim.Adam(m.stage_parameters(stage), lr=2e-3)
    w = dict(m.cfg.loss.weights)

    def total(train):
        losses = m.stage_losses(stage, batch, train=train)
        return sum(w[k] * v for k, v in losses.items())

    def fixed():  # the live networks on one fixed draw of timesteps and noise
        torch.manual_seed(123)
        with torch.no_grad():
            return float(total(True))

    before = fixed()
    for _ in range(15):
        opt.zero_grad()
        total(True).backward()
        opt.step()
    after = fixed()
    assert after < 0.8 * before, (before, after)


def test_generate_returns_finite_motion_and_keeps_hard_cue(tiny_module):
    m, batch = tiny_module
    seen = {}

    def spy(x, i, t):
        if i == -1:
            seen["final"] = x.clone()
        return None

    out = m.generate(batch, generator=torch.Generator().manual_seed(0), step_callback=spy)
    assert out.shape == (2, 240, 300) and torch.isfinite(out).all()
    prims, centres = m.generate_primitives(batch, generator=torch.Generator().manual_seed(0))
    assert prims.shape == (2, 5 * 8, 157) and centres.shape == (2, 3)
    values, hard, _ = L.build_cues(prims, centres, m.rep, 240, window=8, hard=4)
    torch.testing.assert_close(seen["final"][hard], values[hard])
    again = m.generate(batch, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(again, out)


def test_discriminator_switch(tiny_module):
    from mospa.baselines.lodge import LODGEModule
    from mospa.config import compose

    m = LODGEModule(compose(TINY_LODGE + ["model.lodge.discriminator=true"]), audio_dim=10)
    _, batch = tiny_module
    m.prepare_from_data(batch["motion"])
    loc = m.stage_losses("local", batch, train=True)
    assert "local_adv" in loc and torch.isfinite(loc["local_adv"])
    assert m.loss_weights(0)["local_adv"] == pytest.approx(0.01)
    assert not {id(p) for p in m.net["disc"].parameters()} & {id(p) for p in m.stage_parameters("local")}


def test_trains_through_lightning_across_both_stages_and_reloads(tmp_path):
    import csv

    from fakesam import write_fake_sam
    from mospa.config import compose
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    root = tmp_path / "sam"
    write_fake_sam(root, n_train=3, n_val=1, n_test=1, seconds=8.5, sr=16000)
    run = tmp_path / "run"
    cfg = compose(["experiment=demo", *TINY_LODGE, f"data.root={root}", f"run.dir={run}",
                   "data.batch_size=2", "data.feature_parts=[mfcc,rms,active]", "data.extract_workers=1",
                   "model.lodge.discriminator=true",
                   "train.sample_clips=1", "train.sample_every_n_epochs=1", "trainer.enable_progress_bar=false",
                   "trainer.log_every_n_steps=1"])
    train(cfg)
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    stages = sorted({float(r["train/stage"]) for r in rows if r.get("train/stage")})
    assert stages == [0.0, 1.0]
    assert any(r.get("train/global_simple") for r in rows) and any(r.get("train/local_simple") for r in rows)
    assert any(r.get("train/disc") for r in rows)
    m = load_checkpoint(run / "checkpoints" / "last.ckpt")
    assert type(m).__name__ == "LODGEModule"
    assert float(m.normalizer.span.abs().sum()) != 2.0 * 157  # the fitted normaliser came back
    a = m.audio_dim
    cond = {"audio": torch.randn(1, 240, a), "ssl": torch.randn(1, 240, 3), "genre": torch.tensor([1])}
    out = m.generate(cond, generator=torch.Generator().manual_seed(0))
    assert out.shape == (1, 240, 300) and torch.isfinite(out).all()
