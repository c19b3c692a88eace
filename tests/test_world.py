"""Sources placed in the world (mospa.generation.world): the closed-loop SSL track, checked against the
generated motion with a plain numpy formula, for every model that continues by inpainting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mospa.body.rotations import sixd_to_matrix
from mospa.config import compose
from mospa.data.datamodule import hold_ssl
from mospa.data.motion import ROOT_POS, ROOT_ROT
from mospa.training.registry import build_module
from mospa.generation.world import Hops, WorldSourceError, generate_world, local_track, world_sources

from helpers import numpy_local

TINY = [
    "experiment=demo",
    "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64", "model.audio_hidden=32",
    "model.popdg.joint_dim=8", "data.window=40", "diffusion.sample_steps=2",
]


def test_local_track_is_the_numpy_formula():
    g = torch.Generator().manual_seed(0)
    motion = torch.randn(2, 7, 300, generator=g, dtype=torch.float64)
    src = torch.randn(2, 7, 3, generator=g, dtype=torch.float64)
    # mospa's 6D convention is checked against numpy on its own matrices: first two columns
    rot = sixd_to_matrix(motion[..., ROOT_ROT])
    ref = np.einsum("...ji,...j->...i", rot.numpy(), (src - motion[..., ROOT_POS]).numpy())
    np.testing.assert_allclose(local_track(src, motion).numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(local_track(src, motion).numpy(),
                               numpy_local(src.numpy(), motion[..., ROOT_ROT].numpy(), motion[..., ROOT_POS].numpy()),
                               atol=1e-10)


def test_world_sources_tell_static_from_moving():
    from mospa.evaluation.metrics.spatial import ssl_to_world

    t = 20
    motion = torch.zeros(2, t, 300, dtype=torch.float64)
    motion[..., ROOT_ROT] = torch.tensor([1.0, 0, 0, 0, 1, 0], dtype=torch.float64)  # identity
    motion[:, :, 2] = torch.linspace(0, 1, t)  # walking 1 m along +z
    world = torch.zeros(2, t, 3, dtype=torch.float64)
    world[0] = torch.tensor([2.0, 1.0, 3.0])  # static
    world[1, :, 0] = torch.linspace(-2, 2, t)  # moving along x
    local = world - motion[..., ROOT_POS]
    np.testing.assert_allclose(ssl_to_world(local, motion).numpy(), world.numpy(), atol=1e-12)
    src, moving = world_sources(local, motion)
    assert moving.tolist() == [False, True]
    np.testing.assert_allclose(src.numpy(), world.numpy(), atol=1e-12)
    # a path that wobbles under the tolerance is static: its first frame's position everywhere
    local[0, :, 0] += 0.01 * torch.sin(torch.arange(t, dtype=torch.float64))
    src, moving = world_sources(local, motion)
    assert moving.tolist() == [False, True]
    assert (src[0] == src[0, :1]).all()


def test_hold_ssl_sees_the_source_from_frame_k():
    rng = np.random.default_rng(0)
    t = 30
    yaw = np.linspace(0, np.pi / 2, t)  # turning 90 deg left, walking
    c, s = np.cos(yaw), np.sin(yaw)
    motion = np.zeros((t, 300))
    motion[:, 75:81] = np.stack([c, np.zeros(t), -s, np.zeros(t), np.ones(t), np.zeros(t)], 1)  # yaw about +y
    motion[:, 0:3] = np.stack([np.linspace(0, 1, t), np.full(t, 0.9), np.zeros(t)], 1)
    world = np.array([2.0, 1.2, 0.5]) + rng.normal(0, 0.01, (t, 3))
    local = numpy_local(world, motion[:, 75:81], motion[:, 0:3])
    for k in (0, 11, t - 1):
        held = hold_ssl(local.astype(np.float32), motion.astype(np.float32), k)
        np.testing.assert_allclose(held[:k + 1], local[:k + 1], atol=1e-5)
        ref = numpy_local(world[k:], np.repeat(motion[k:k + 1, 75:81], t - k, 0), np.repeat(motion[k:k + 1, 0:3], t - k, 0))
        np.testing.assert_allclose(held[k:], ref, atol=1e-5)
    # the held track does not turn: the true one swings by ~90 deg
    held = hold_ssl(local.astype(np.float32), motion.astype(np.float32), 0)
    az = np.degrees(np.arctan2(held[:, 0], held[:, 2]))
    az_true = np.degrees(np.arctan2(local[:, 0], local[:, 2]))
    assert np.ptp(az) < 2 and np.ptp(az_true) > 60


@pytest.mark.parametrize("model", ["mospa", "edge", "popdg"])
def test_the_fed_track_is_the_source_seen_from_the_generated_root(model):
    """Every hop after the first is fed the world source seen from the root pose of the last
    frame already generated (checked with numpy against the output motion); the first hop one
    held pose (a static source: one constant local position)."""
    torch.manual_seed(0)
    module = build_module(compose([*TINY, f"model={model}"]), audio_dim=12).eval()
    b, frames, hop = 2, 70, 16  # window 40: hops at 0, 16, 32, 48, 64 (the last one 6 frames)
    audio = torch.randn(b, frames, 12)
    src = torch.tensor([[2.0, 1.0, 0.5], [-1.0, 1.5, 2.0]])
    motion, fed = generate_world(module, audio, src, torch.tensor([0, 2]), hops=Hops(hop=hop, context=20),
                                 steps=2, generator=torch.Generator().manual_seed(1))
    assert motion.shape == (b, frames, 300) and fed.shape == (b, frames, 3)
    m, f = motion.double().numpy(), fed.double().numpy()
    for h in range(hop, frames, hop):
        n = min(hop, frames - h)
        for i in range(b):
            ref = numpy_local(np.repeat(src[i:i + 1].double().numpy(), n, 0), np.repeat(m[i, h - 1:h, 75:81], n, 0),
                              np.repeat(m[i, h - 1:h, 0:3], n, 0))
            np.testing.assert_allclose(f[i, h:h + n], ref, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(f[:, :hop], np.repeat(f[:, :1], hop, axis=1), atol=1e-6)
    # a moving source: each fed frame sees that frame's world position
    path = torch.zeros(b, frames, 3)
    path[:, :, 0] = torch.linspace(-2, 2, frames)
    path[:, :, 2] = 1.0
    motion, fed = generate_world(module, audio, path, torch.tensor([0, 2]), hops=Hops(hop=hop, context=20),
                                 steps=2, generator=torch.Generator().manual_seed(1))
    m, f = motion.double().numpy(), fed.double().numpy()
    h, n = 2 * hop, hop
    ref = numpy_local(path[0, h:h + n].double().numpy(), np.repeat(m[0, h - 1:h, 75:81], n, 0),
                      np.repeat(m[0, h - 1:h, 0:3], n, 0))
    np.testing.assert_allclose(f[0, h:h + n], ref, rtol=1e-4, atol=1e-4)


def test_refresh_feeds_the_x0_estimate_and_is_seeded():
    module = build_module(compose([*TINY, "model=mospa"]), audio_dim=12).eval()
    audio = torch.randn(1, 50, 12)
    src = torch.tensor([[2.0, 1.0, 0.5]])
    kw = dict(steps=3, hops=Hops(hop=20, refresh=True))
    m1, f1 = generate_world(module, audio, src, torch.tensor([1]), generator=torch.Generator().manual_seed(3), **kw)
    m2, f2 = generate_world(module, audio, src, torch.tensor([1]), generator=torch.Generator().manual_seed(3), **kw)
    assert torch.equal(m1, m2) and torch.equal(f1, f2)
    # refreshed from a per-frame estimate, the track of a hop is no longer one held view
    assert (f1[0, 20:40] - f1[0, 20:21]).abs().max() > 1e-4
    _, fh = generate_world(module, audio, src, torch.tensor([1]), generator=torch.Generator().manual_seed(3),
                           steps=3, hops=Hops(hop=20))
    assert (fh[0, 20:40] - fh[0, 20:21]).abs().max() < 1e-5


def test_hop_settings_and_one_window_models_are_refused():
    with pytest.raises(WorldSourceError, match="sample.hop=0"):
        Hops(hop=0).resolved(240)
    with pytest.raises(WorldSourceError, match="sample.context=230"):
        Hops(hop=30, context=230).resolved(240)
    assert Hops().resolved(240) == (30, 210) and Hops(hop=60, context=0).resolved(240) == (60, 0)
    lodge = build_module(compose([*TINY, "model=lodge", "data.window=48", "model.lodge.num_primitives=1"]),
                         audio_dim=12)
    with pytest.raises(WorldSourceError, match="continues by inpainting"):
        generate_world(lodge, torch.zeros(1, 48, 12), torch.zeros(1, 3), torch.tensor([0]))


def test_the_window_dataset_serves_held_tracks():
    from mospa.data.datamodule import Sequence, WindowDataset

    t = 30
    yaw = np.linspace(0, np.pi / 2, t)
    c, s = np.cos(yaw), np.sin(yaw)
    motion = np.zeros((t, 300), np.float32)
    motion[:, 75:81] = np.stack([c, np.zeros(t), -s, np.zeros(t), np.ones(t), np.zeros(t)], 1)
    motion[:, 1] = 0.9
    local = numpy_local(np.array([2.0, 1.2, 0.5]), motion[:, 75:81], motion[:, 0:3]).astype(np.float32)
    seq = Sequence(id="0000", genre=0, audio=np.zeros((t, 4), np.float32), ssl=local, motion=motion)
    torch.manual_seed(0)
    start = WindowDataset([seq], [(0, 0)], t, ssl_hold=1.0, ssl_hold_start=1.0)
    for _ in range(3):
        np.testing.assert_allclose(start[0]["ssl"].numpy(), hold_ssl(local, motion, 0), atol=1e-6)
    anywhere = WindowDataset([seq], [(0, 0)], t, ssl_hold=1.0)
    served = [anywhere[0]["ssl"].numpy() for _ in range(20)]
    for x in served:  # each is the track held from some frame k
        k = int(np.argmax(np.abs(x - local).max(axis=1) > 1e-5)) - 1
        k = max(k, 0) if np.abs(x - local).max() > 1e-5 else t - 1
        np.testing.assert_allclose(x, hold_ssl(local, motion, k), atol=1e-5)
    assert len({round(float(x[-1, 0]), 4) for x in served}) > 3  # from several frames
    never = WindowDataset([seq], [(0, 0)], t)
    np.testing.assert_array_equal(never[0]["ssl"].numpy(), local)
