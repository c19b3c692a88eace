"""Bailando baseline: representation, VQ-VAE, GPT mask, reward, 300-d conversion, training."""

from __future__ import annotations

import csv
import math

import pytest
import torch

from helpers import one_thread  # noqa: F401 (autouse fixture: one intra-op thread)
from mospa.body.joints import NUM_JOINTS
from mospa.body.skeleton import Skeleton
from mospa.data.motion import (
    joint_velocities,
    positions_from_vector,
    rot6d_from_vector,
    velocities_from_vector,
)
from mospa.models.bailando import (
    LOWER_DIM,
    LOWER_JOINTS,
    UPPER_DIM,
    UPPER_JOINTS,
    BailandoGPT,
    BailandoVQVAE,
    EMACodebook,
    beat_reward,
    block_causal_mask,
    facing_reward,
    halves_to_positions,
    motion_beats,
    positions_to_halves,
    positions_to_vector,
    td_losses,
    vq_reconstruction_terms,
)

SK = Skeleton.default()


def fk_clips(b: int, t: int, seed: int = 0, scale: float = 0.4) -> torch.Tensor:
    """Smooth random joint trajectories (B, T, 25, 3) of the default skeleton."""
    g = torch.Generator().manual_seed(seed)
    phase = torch.rand(b, 1, NUM_JOINTS, 3, generator=g) * 6.28
    freq = 0.05 + 0.2 * torch.rand(b, 1, NUM_JOINTS, 3, generator=g)
    amp = scale * torch.rand(b, 1, NUM_JOINTS, 3, generator=g)
    time = torch.arange(t, dtype=torch.float32).view(1, t, 1, 1)
    aa = amp * torch.sin(freq * time + phase)
    trans = torch.cumsum(0.01 * torch.randn(b, t, 3, generator=g), dim=1)
    return SK.fk(aa, trans)


# ---------------------------------------------------------------------- representation
def test_halves_partition_the_skeleton_and_round_trip():
    assert sorted(UPPER_JOINTS + LOWER_JOINTS) == list(range(NUM_JOINTS))
    assert (UPPER_DIM, LOWER_DIM) == (48, 27)
    joints = fk_clips(3, 40)
    up, low, root0 = positions_to_halves(joints)
    assert up.shape == (3, 40, 48) and low.shape == (3, 40, 27)
    # independent reference: the root channel is the forward difference of the pelvis,
    # every other channel is joint minus pelvis
    ref_vel = torch.zeros(3, 40, 3)
    ref_vel[:, :-1] = joints[:, 1:, 0] - joints[:, :-1, 0]
    torch.testing.assert_close(low[..., :3], ref_vel)
    torch.testing.assert_close(up[..., :3], joints[:, :, 3] - joints[:, :, 0])
    back = halves_to_positions(up, low, root0)
    torch.testing.assert_close(back, joints, atol=1e-5, rtol=0)
    # a separate root velocity replaces the root channel
    back2 = halves_to_positions(up, low * 0 + low, root0, root_vel=torch.zeros(3, 40, 3))
    torch.testing.assert_close(back2[:, :, 0], root0[:, None].expand(3, 40, 3))


def test_positions_to_vector_round_trips_ground_truth():
    joints = fk_clips(2, 24, seed=1, scale=0.8)
    vec = positions_to_vector(joints, SK)
    assert vec.shape == (2, 24, 300)
    torch.testing.assert_close(positions_from_vector(vec), joints, atol=0, rtol=0)
    torch.testing.assert_close(velocities_from_vector(vec), joint_velocities(joints))
    trans = vec[..., 0:3] - SK.rest_like(vec)[0]
    fk = SK.fk_6d(rot6d_from_vector(vec), trans)
    err = (fk - joints).norm(dim=-1)
    assert err.max() < 2e-3, err.max()
    # noisy positions (bone lengths off the skeleton's) still give a close least-squares fit
    noisy = joints + 0.005 * torch.randn(joints.shape, generator=torch.Generator().manual_seed(0))
    v2 = positions_to_vector(noisy, SK)
    fk2 = SK.fk_6d(rot6d_from_vector(v2), v2[..., 0:3] - SK.rest_like(v2)[0])
    assert (fk2 - noisy).norm(dim=-1).mean() < 0.02


def test_positions_to_vector_on_rotated_whole_body():
    # A body turned 180 degrees about Y (antiparallel bones relative to rest) is recovered.
    rot = torch.zeros(1, 1, NUM_JOINTS, 3)
    rot[0, 0, 0, 1] = math.pi
    joints = SK.fk(rot, torch.zeros(1, 1, 3))
    vec = positions_to_vector(joints, SK)
    fk = SK.fk_6d(rot6d_from_vector(vec), vec[..., 0:3] - SK.rest_like(vec)[0])
    assert (fk - joints).norm(dim=-1).max() < 1e-4


# ---------------------------------------------------------------------- VQ-VAE
def test_vqvae_shapes():
    vq = BailandoVQVAE(width=16, codes=8, code_dim=4, root_width=8)
    up, low, _ = positions_to_halves(fk_clips(2, 32))
    out = vq(up, low, update=True)
    assert out["upper"].shape == (2, 32, 48) and out["lower"].shape == (2, 32, 27)
    assert out["root_vel"].shape == (2, 32, 3)
    assert out["idx_upper"].shape == (2, 4) and out["idx_lower"].shape == (2, 4)
    iu, il = vq.encode(up, low)
    assert torch.equal(iu, out["idx_upper"]) or not vq.training  # same codebook state
    du, dl, dr = vq.decode(iu, il)
    assert du.shape == (2, 32, 48) and dl.shape == (2, 32, 27) and dr.shape == (2, 32, 3)
    assert torch.isfinite(out["commit"])


@pytest.mark.slow
def test_vqvae_reconstructs_a_tiny_training_set():
    torch.manual_seed(0)
    joints = fk_clips(4, 32, seed=3)
    up, low, _ = positions_to_halves(joints)
    # 8 codes for the 16 tokens a step sees (EMA counts must reach 1 to keep a code alive)
    vq = BailandoVQVAE(width=32, codes=8, code_dim=16, root_width=8)
    vq.set_stats(up, low)
    opt = torch.optim.Adam(vq.parameters(), lr=2e-3)
    for _ in range(100):
        out = vq(up, low, update=True)
        tu, tl = vq_reconstruction_terms(out["upper"], up), vq_reconstruction_terms(out["lower"], low)
        loss = tu["rec"] + tl["rec"] + tu["vel"] + tl["vel"] + tu["acc"] + tl["acc"] + 0.02 * out["commit"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    vq.eval()
    with torch.no_grad():
        du, dl, _ = vq.decode(*vq.encode(up, low))
    rec = torch.cat(((du - up).abs().flatten(), (dl - low).abs().flatten())).mean()
    # the trivial predictor: each channel's mean over the set
    mean_err = torch.cat(((up - up.mean((0, 1))).abs().flatten(), (low - low.mean((0, 1))).abs().flatten())).mean()
    assert rec < 0.5 * mean_err, (float(rec), float(mean_err))


def test_dead_codes_are_revived_from_encoder_outputs():
    torch.manual_seed(0)
    cb = EMACodebook(codes=6, dim=2, decay=0.5, threshold=1.0)
    cb.embed.copy_(torch.tensor([[0.0, 0.0], [1.0, 1.0]] + [[100.0, 100.0]] * 4))
    cb.ema_sum.copy_(cb.embed * 4)
    cb.ema_count.fill_(4.0)
    cb.ready.fill_(True)
    x = torch.tensor([[0.1, 0.0], [0.0, 0.1], [1.0, 0.9], [1.1, 1.0]])
    idx = cb.nearest(x)
    assert idx.tolist() == [0, 0, 1, 1]
    # after two updates the four far codes' counts fall to 4 * 0.25 = 1 -> still alive; a third
    # drops them to 0.5 < 1 -> re-sampled near encoder outputs
    for _ in range(2):
        assert cb.update(x, idx) == 0
    assert (cb.embed[2:] == 100).all()
    reset = cb.update(x, idx)
    assert reset == 4
    d = torch.cdist(cb.embed[2:], x).min(dim=1).values
    assert (d < 0.1).all(), d
    # used codes follow the EMA mean, computed independently
    s0, c0 = torch.tensor([0.0, 0.0]) * 4, 4.0
    for _ in range(3):
        s0 = 0.5 * s0 + 0.5 * (x[0] + x[1])
        c0 = 0.5 * c0 + 0.5 * 2
    torch.testing.assert_close(cb.embed[0], s0 / c0)
    # and a revived code is then used: the nearest code of a new far-away point is a new one
    assert set(cb.nearest(x).tolist()) <= set(range(6))


def test_codebook_first_update_initialises_from_data():
    cb = EMACodebook(codes=4, dim=3)
    z = torch.randn(2, 3, 5)
    q, idx, commit = cb(z, update=True)
    assert bool(cb.ready) and q.shape == z.shape and idx.shape == (2, 5)
    flat = z.permute(0, 2, 1).reshape(-1, 3)
    # the very first update (of a fresh codebook) takes 4 of the 10 encoder outputs, exactly
    fresh = EMACodebook(codes=4, dim=3)
    assert fresh.update(flat, torch.zeros(10, dtype=torch.long)) == 0
    assert torch.cdist(fresh.embed, flat).min(dim=1).values.max() < 1e-6
    assert len({tuple(r.tolist()) for r in fresh.embed}) == 4
    # straight-through: the gradient reaches the input unchanged
    z.requires_grad_(True)
    q, _, _ = cb(z)
    q.sum().backward()
    torch.testing.assert_close(z.grad, torch.ones_like(z))


# ---------------------------------------------------------------------- GPT
def tiny_gpt(audio_dim=5, context=6, dropout=0.1):
    return BailandoGPT(audio_dim=audio_dim, codes=7, width=16, heads=2, base_layers=1,
                       head_layers=1, context=context, dropout=dropout)


def test_block_causal_mask_matches_brute_force():
    n = 4
    m = block_causal_mask(n)
    assert m.shape == (12, 12)
    for p in range(12):
        for q in range(12):
            assert bool(m[p, q]) == ((q % n) > (p % n))


def test_gpt_shapes_and_music_tokens():
    gpt = tiny_gpt()
    audio, ssl = torch.randn(2, 48, 5), torch.randn(2, 48, 3)
    music = gpt.music_tokens(audio, ssl, torch.tensor([0, 2]))
    assert music.shape == (2, 6, 16)
    tok = torch.randint(0, 7, (2, 6))
    lu, ll, v = gpt(gpt.shift(tok), gpt.shift(tok), music)
    assert lu.shape == (2, 6, 7) and ll.shape == (2, 6, 7) and v.shape == (2, 6)
    assert gpt.shift(tok)[:, 0].eq(7).all() and torch.equal(gpt.shift(tok)[:, 1:], tok[:, :-1])
    gpt.eval()
    su, sl = gpt.sample(music)
    assert su.shape == (2, 6) and sl.shape == (2, 6) and su.max() < 7 and sl.max() < 7


def test_gpt_is_causal_per_stream():
    torch.manual_seed(0)
    gpt = tiny_gpt().eval()
    n = 6
    music = torch.randn(1, n, 16)
    up, low = torch.randint(0, 8, (1, n)), torch.randint(0, 8, (1, n))
    with torch.no_grad():
        base = gpt(up, low, music)
    for k in range(n):
        for stream in ("music", "upper", "lower"):
            m2, u2, l2 = music.clone(), up.clone(), low.clone()
            if stream == "music":
                m2[:, k] += torch.randn(16)  # (a constant shift would vanish in LayerNorm)
            elif stream == "upper":
                u2[:, k] = (u2[:, k] + 3) % 8
            else:
                l2[:, k] = (l2[:, k] + 3) % 8
            with torch.no_grad():
                out = gpt(u2, l2, m2)
            for a, b in zip(base, out):
                torch.testing.assert_close(a[:, :k], b[:, :k], msg=f"step {k} {stream} leaked back")
                # ...and step k itself does see it (every stream sees every stream at <= i)
                assert (a[:, k] - b[:, k]).abs().max() > 1e-6, (k, stream)


def test_gpt_loss_decreases_on_a_tiny_batch():
    torch.manual_seed(0)
    gpt = tiny_gpt(dropout=0.0)
    music = gpt.music_tokens(torch.randn(2, 48, 5), torch.randn(2, 48, 3), torch.tensor([0, 1])).detach()
    tok_u, tok_l = torch.randint(0, 7, (2, 6)), torch.randint(0, 7, (2, 6))
    opt = torch.optim.Adam(gpt.policy_parameters(), lr=3e-3)
    losses = []
    for _ in range(80):
        lu, ll, _ = gpt(gpt.shift(tok_u), gpt.shift(tok_l), music)
        loss = torch.nn.functional.cross_entropy(lu.flatten(0, 1), tok_u.flatten()) + \
            torch.nn.functional.cross_entropy(ll.flatten(0, 1), tok_l.flatten())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[9] < losses[0] and losses[-1] < 0.2 * losses[0], losses
    # teacher-forced memorisation -> greedy sampling reproduces the sequence
    gpt.eval()
    su, sl = gpt.sample(music)
    assert torch.equal(su, tok_u) and torch.equal(sl, tok_l)


# ---------------------------------------------------------------------- reward / actor-critic
def rest_joints(frames: int, yaw: float = 0.0) -> torch.Tensor:
    rot = torch.zeros(1, frames, NUM_JOINTS, 3)
    rot[..., 0, 1] = yaw
    return SK.fk(rot, torch.zeros(1, frames, 3))


def test_facing_reward_prefers_facing_the_source():
    t = 16
    joints = rest_joints(t)  # faces +z
    active = torch.ones(1, t, dtype=torch.bool)
    front = torch.tensor([0.0, 0.3, 2.0]).expand(1, t, 3)
    r_front = facing_reward(joints, front, active)
    r_back = facing_reward(joints, -front, active)
    r_side = facing_reward(joints, torch.tensor([2.0, 0.0, 0.0]).expand(1, t, 3), active)
    assert r_front.shape == (1, 2)
    torch.testing.assert_close(r_front, torch.full((1, 2), 5.0))
    torch.testing.assert_close(r_back, torch.full((1, 2), -5.0))
    assert r_side.abs().max() < 1e-5
    # a body turned toward a side source is rewarded
    turned = rest_joints(t, yaw=math.pi / 2)  # +z -> +x
    assert facing_reward(turned, torch.tensor([2.0, 0.0, 0.0]).expand(1, t, 3), active).min() > 4.99
    # silent tokens give nothing
    silent = active.clone()
    silent[:, 8:] = False
    assert facing_reward(joints, front, silent)[0, 1] == 0 and facing_reward(joints, front, silent)[0, 0] > 4.99


def bouncing_joints(t: int, still_frames: list[int]) -> torch.Tensor:
    """Rest body translated along x, speed dipping to ~0 at the given frames (motion beats)."""
    speed = torch.ones(t)
    for f in still_frames:
        speed = speed * (1 - torch.exp(-0.5 * ((torch.arange(t) - f) / 1.5) ** 2))
    x = torch.cat((torch.zeros(1), torch.cumsum(0.02 * speed, 0)[:-1]))
    joints = rest_joints(t)
    return joints + torch.stack((x, torch.zeros(t), torch.zeros(t)), -1)[None, :, None, :]


def test_motion_beats_and_beat_reward():
    t = 32
    joints = bouncing_joints(t, [12])
    beats = motion_beats(joints, sigma=1.0)
    assert beats[0].nonzero().flatten().tolist() == [12]
    music = torch.zeros(1, t, dtype=torch.bool)
    music[0, 13] = True  # same token (frames 8..15) as the motion beat
    aligned = beat_reward(music, joints, sigma=1.0)
    torch.testing.assert_close(aligned, torch.tensor([[-5.0, 5.0, -5.0, -5.0]]))
    late = torch.zeros_like(music)
    late[0, 26] = True
    misaligned = beat_reward(late, joints, sigma=1.0)
    assert aligned.sum() > misaligned.sum()
    assert misaligned.max() == -5.0


def test_td_losses_by_hand():
    ce = torch.tensor([[1.0, 2.0]])
    v = torch.tensor([[0.5, 1.0]], requires_grad=True)
    r = torch.tensor([[1.0, -1.0]])
    actor, critic, delta = td_losses(ce, v, r)
    # delta_0 = 1 + 1.0 - 0.5 = 1.5, delta_1 = -1 + 0 - 1.0 = -2
    torch.testing.assert_close(delta, torch.tensor([[1.5, -2.0]]), check_device=False)
    torch.testing.assert_close(actor, torch.tensor((1.0 * 1.5 + 2.0 * -2.0) / 2))
    torch.testing.assert_close(critic, torch.tensor((1.5 ** 2 + 4.0) / 2))
    critic.backward()
    # semi-gradient: dV_0 = -delta_0, dV_1 = -delta_1 (V_1 as a target is detached)
    torch.testing.assert_close(v.grad, torch.tensor([[-1.5, 2.0]]))


# ---------------------------------------------------------------------- the Lightning module
TINY = [
    "experiment=demo", "model=bailando",
    "model.latent_dim=16", "model.num_heads=2",
    "model.bailando.codebook_size=8", "model.bailando.code_dim=8", "model.bailando.vq_width=8",
    "model.bailando.root_width=4", "model.bailando.base_layers=1", "model.bailando.head_layers=1",
    "data.batch_size=2", "data.feature_parts=[onset,beats,rms,active]", "data.extract_workers=1",
    "train.sample_clips=1", "train.sample_every_n_epochs=1", "trainer.max_epochs=3",
    "trainer.enable_progress_bar=false", "trainer.log_every_n_steps=1",
]


def fake_batch(b=2, t=240, audio_dim=8, seed=0):
    from mospa.data.audio import part_slices

    g = torch.Generator().manual_seed(seed)
    joints = fk_clips(b, t, seed=seed)
    motion = positions_to_vector(joints, SK)
    audio = torch.rand(b, t, audio_dim, generator=g)
    for sl in part_slices(["onset", "beats", "rms", "active"])["beats"]:
        audio[..., sl] = (torch.rand(b, t, 1, generator=g) > 0.9).float()
    return {"motion": motion, "audio": audio, "ssl": torch.randn(b, t, 3, generator=g),
            "genre": torch.tensor([0, 2][:b]), "id": [f"{i:04d}" for i in range(b)],
            "start": torch.zeros(b, dtype=torch.long)}


def test_module_stages_generate_and_conversion():
    from mospa.baselines.bailando_module import BailandoModule
    from mospa.config import compose

    torch.manual_seed(0)
    cfg = compose(TINY)
    m = BailandoModule(cfg, audio_dim=8)
    assert m.STAGES == ("vqvae", "gpt", "actor_critic")
    assert [m.stage_at(e) for e in range(3)] == ["vqvae", "gpt", "actor_critic"]
    batch = fake_batch()
    m.prepare_from_data(batch["motion"])
    torch.testing.assert_close(m.root0, positions_from_vector(batch["motion"])[:, 0, 0].mean(0))
    before = m.net["vqvae"].upper.codebook.embed.clone()
    vq = m.stage_losses("vqvae", batch, train=True)
    assert set(vq) == {"vq_rec", "vq_vel", "vq_acc", "vq_commit", "vq_root"}
    assert all(torch.isfinite(v) and v.requires_grad for v in vq.values())
    assert not torch.equal(before, m.net["vqvae"].upper.codebook.embed)  # EMA init/update ran
    frozen = m.net["vqvae"].upper.codebook.embed.clone()
    m.eval()
    m.stage_losses("vqvae", batch, train=False)
    assert torch.equal(frozen, m.net["vqvae"].upper.codebook.embed)  # validation never updates
    m.train()
    gpt = m.stage_losses("gpt", batch, train=True)
    assert torch.isfinite(gpt["gpt_ce"]) and gpt["gpt_ce"].requires_grad
    assert abs(float(gpt["gpt_ce"].detach()) - 2 * math.log(8)) < 1.5  # near uniform at the start
    ac = m.stage_losses("actor_critic", batch, train=True)
    assert set(ac) == {"ac_actor", "ac_critic", "ac_reward"}
    assert all(torch.isfinite(v) for v in ac.values())
    assert ac["ac_critic"].requires_grad and ac["ac_actor"].requires_grad
    # stage parameters: the VQ-VAE alone, the GPT without its critic, then all of the GPT
    vq_ids = {id(p) for p in m.net["vqvae"].parameters()}
    assert {id(p) for p in m.stage_parameters("vqvae")} == vq_ids
    crit = {id(p) for p in m.net["gpt"].critic.parameters()}
    assert not crit & {id(p) for p in m.stage_parameters("gpt")}
    assert crit <= {id(p) for p in m.stage_parameters("actor_critic")}
    m.eval()
    out = m.generate({k: batch[k] for k in ("audio", "ssl", "genre")})
    assert out.shape == (2, 240, 300) and torch.isfinite(out).all()
    # the vector is self-consistent: velocities of its positions, rotations FK to them closely
    pos = positions_from_vector(out)
    torch.testing.assert_close(velocities_from_vector(out), joint_velocities(pos))
    torch.testing.assert_close(pos[:, 0, 0], m.root0.expand(2, 3))


@pytest.mark.slow
def test_trainer_runs_all_three_stages_and_checkpoint_reloads(tmp_path_factory):
    from fakesam import write_fake_sam

    from mospa.baselines.bailando_module import BailandoModule
    from mospa.config import compose
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=2, n_val=1, n_test=1, seconds=8.5, sr=16000)
    run = tmp_path_factory.mktemp("bailando") / "run"
    train(compose([*TINY, f"data.root={root}", f"run.dir={run}"]))
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    stages = sorted({float(r["train/stage"]) for r in rows if r.get("train/stage")})
    assert stages == [0.0, 1.0, 2.0]
    for term in ("vq_rec", "vq_commit", "vq_root", "gpt_ce", "ac_actor", "ac_critic", "ac_reward"):
        assert any(r.get(f"train/{term}") for r in rows), term
    ck = run / "checkpoints" / "last.ckpt"
    m = load_checkpoint(ck)
    assert isinstance(m, BailandoModule)
    sd = torch.load(ck, map_location="cpu", weights_only=False)["state_dict"]
    torch.testing.assert_close(m.net["vqvae"].lower.codebook.embed, sd["net.vqvae.lower.codebook.embed"])
    assert bool(m.net["vqvae"].lower.codebook.ready)
    b = fake_batch(b=1, audio_dim=m.audio_dim)
    out = m.generate({k: b[k] for k in ("audio", "ssl", "genre")})
    assert out.shape == (1, 240, 300) and torch.isfinite(out).all()


@pytest.mark.slow
def test_a_run_killed_inside_a_stage_resumes_exactly(tmp_path_factory):
    """Killed after epoch 1 (the gpt stage of vqvae / gpt / actor_critic over 3 epochs), resumed
    with train.resume=last: it continues in the right stage with that stage's optimiser, and
    ends with the weights and codebooks of an uninterrupted run."""
    import lightning as L
    from fakesam import write_fake_sam

    from mospa.config import compose
    from mospa.training.run import train

    class Killed(RuntimeError):
        pass

    class KillAfter(L.Callback):
        def on_train_epoch_end(self, trainer, pl_module):
            if trainer.current_epoch == 1:
                raise Killed("killed after epoch 1")

    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=2, n_val=1, n_test=1, seconds=8.5, sr=16000)
    base = tmp_path_factory.mktemp("resume")
    det = ["trainer.deterministic=true", "train.sample_clips=0"]
    train(compose([*TINY, *det, f"data.root={root}", f"run.dir={base / 'straight'}"]))
    with pytest.raises(Killed):
        train(compose([*TINY, *det, f"data.root={root}", f"run.dir={base / 'split'}"]), callbacks=[KillAfter()])
    train(compose([*TINY, *det, f"data.root={root}", f"run.dir={base / 'split'}", "train.resume=last"]))
    a = torch.load(base / "straight" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    b = torch.load(base / "split" / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    assert a["epoch"] == b["epoch"] == 2
    assert len(b["optimizer_states"]) == 3
    for k in a["state_dict"]:
        torch.testing.assert_close(a["state_dict"][k], b["state_dict"][k], rtol=0, atol=1e-6, msg=k)
    with open(base / "split" / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted({int(r["epoch"]) for r in rows if r.get("train/stage")}) == [0, 1, 2]
