"""Heard mode (issue 23): the ears rendered hop by hop from the generated head."""

from __future__ import annotations

import numpy as np
import pytest
import soundfile as sf
import torch
from scipy.spatial.transform import Rotation

from helpers import one_thread  # noqa: F401  (autouse fixture)
from mospa.body.skeleton import Skeleton
from mospa.cli import main
from mospa.generation.heard import (INITIAL_HEAD_HEIGHT, SAMPLES_PER_FRAME, generate_heard, head_pose, initial_pose,
                         rerender_ears)
from test_bad_input import _refused, junk_ckpt, tiny_ckpt, wavs  # noqa: F401  (fixtures)

SR = 30720
HOP = 20


def _mono(seconds: float, seed: int = 0) -> np.ndarray:
    """A tone with noise bursts (something for the renderer's ITD and shadow to act on)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    y = 0.2 * np.sin(2 * np.pi * 440 * t) + 0.2 * rng.standard_normal(len(t)) * (np.sin(2 * np.pi * 1.5 * t) > 0)
    return y.astype(np.float32)


@pytest.fixture(scope="module")
def module(tiny_ckpt):  # noqa: F811
    from mospa.generation.sample import load_checkpoint

    return load_checkpoint(tiny_ckpt)


@pytest.fixture(scope="module")
def run(module):
    """Two clips in one batch: a static source on the left, a source walking past in front."""
    torch.set_num_threads(1)
    from mospa.generation.world import Hops

    n = int(2.4 * SR) + 300  # 73 frames: hops of 20, 20, 20, 13
    mono = np.stack([_mono(n / SR, 0), _mono(n / SR, 1)])[:, :n]
    frames = -(-n // SAMPLES_PER_FRAME)
    path = np.zeros((2, frames, 3))
    path[0] = [1.5, 1.5, 0.5]
    path[1, :, 0] = np.linspace(-3, 3, frames)
    path[1, :, 1:] = [1.6, 2.0]
    res = generate_heard(module, mono, path, torch.tensor([1, 2]), hops=Hops(hop=HOP), steps=2,
                         generator=torch.Generator().manual_seed(0))
    return mono, path, res


# ---------------------------------------------------------------- (a) the record is honest
def test_recorded_ears_are_the_rerendered_ones_from_the_recorded_poses(run, module):
    mono, path, res = run
    b, t = res.motion.shape[:2]
    assert res.ears.shape == (b, 2, t * SAMPLES_PER_FRAME) and res.hop_starts == [0, 20, 40, 60]
    assert np.abs(res.ears).max() > 1e-3
    again = rerender_ears(mono, path, res.render_pos, res.render_rot, res.hop_starts, motion=res.motion,
                          skeleton=module.skeleton, buffer_frames=res.buffer_frames, lookahead=res.lookahead,
                          renderer=res.renderer)
    np.testing.assert_allclose(again, res.ears, atol=1e-6)
    # a different record (every frame heard from its own head) gives other ears: the replay can tell
    hp, hr = head_pose(res.motion.astype(np.float64), module.skeleton)
    other = rerender_ears(mono, path, hp, hr, res.hop_starts, motion=res.motion, skeleton=module.skeleton,
                          buffer_frames=res.buffer_frames, lookahead=res.lookahead)
    assert np.abs(other - res.ears).max() > 1e-4


def test_render_poses_are_the_outputs_own_heads_at_most_one_hop_behind(run, module):
    from mospa.data.motion import vector_to_sam

    _, _, res = run
    joints = vector_to_sam(res.motion.astype(np.float32), module.skeleton)["joints"]  # (B, T, 25, 3) by FK
    _, head_rot = head_pose(res.motion.astype(np.float64), module.skeleton)
    pos0, rot0 = initial_pose()
    t = res.motion.shape[1]
    for s in res.hop_starts:
        e = min(t, s + HOP)
        if s == 0:  # before the first hop: identity at standing head height
            np.testing.assert_allclose(res.render_pos[:, :e], np.broadcast_to(pos0, (2, e, 3)))
            np.testing.assert_allclose(res.render_rot[:, :e], np.broadcast_to(rot0, (2, e, 3, 3)))
            assert pos0[1] == INITIAL_HEAD_HEIGHT
            continue
        for f in range(s, e):  # the head of frame s - 1: t - HOP <= s - 1 < t
            assert f - HOP <= s - 1 < f
            np.testing.assert_allclose(res.render_pos[:, f], joints[:, s - 1, 15], atol=2e-5)
            np.testing.assert_allclose(res.render_rot[:, f], head_rot[:, s - 1], atol=1e-6)
    # the head moved: the lag is real, frames are not heard from their own pose
    assert np.abs(res.render_pos[:, HOP:] - joints[:, HOP:, 15]).max() > 1e-5


# ---------------------------------------------------------------- (d) the head pose of the 300-d vector
@pytest.mark.parametrize("canonicalize", [False, True])
def test_head_pose_of_the_vector_is_the_synthetic_generators(monkeypatch, canonicalize):
    import mospa.synth.choreography as reactions
    from mospa.data.motion import canonicalize as canon
    from mospa.data.motion import sam_to_vector
    from mospa.synth.generate import plan_dataset, render_sequence

    seen = {}
    real = reactions.generate_motion

    def spy(*a, **k):
        out = real(*a, **k)
        seen.update(out)
        return out

    monkeypatch.setattr(reactions, "generate_motion", spy)
    spec = plan_dataset(4, 1)[0][0]
    seq = render_sequence(spec, 1)
    sk = Skeleton.default()
    vec = sam_to_vector(seq["poses"], seq["trans"], sk, src_fps=120, fps=30, canonicalize=canonicalize)
    pos, rot = head_pose(vec, sk)
    g_pos, g_rot = seen["head_pos"][::4].astype(np.float64), seen["head_rot"][::4].astype(np.float64)
    if canonicalize:  # the data module's canonical world: x' = R_y x + offset (about 0.3 deg here)
        c = canon(seq["poses"][::4].astype(np.float64), seq["trans"][::4].astype(np.float64), sk)
        g_pos, g_rot = g_pos @ c.rotation.T + c.offset, c.rotation @ g_rot
    assert pos.shape == (300, 3) and rot.shape == (300, 3, 3)
    np.testing.assert_allclose(pos, g_pos, atol=1e-5)  # metres: far below 1 mm
    np.testing.assert_allclose(rot, g_rot, atol=1e-5)


# ---------------------------------------------------------------- (b), (c) the command
def _own_view(z) -> np.ndarray:
    """R_root^T (s - p_root) from the npz's own poses / trans, with scipy and numpy only."""
    rot = Rotation.from_rotvec(z["poses"][:, 0].astype(np.float64)).as_matrix()
    p = z["trans"].astype(np.float64) + Skeleton.default().rest_joints.numpy()[0]
    return np.einsum("tji,tj->ti", rot, z["source_world"].astype(np.float64) - p)


def _no_ground_truth(monkeypatch):
    """Every reader of a clip's recorded ears or ground-truth motion / SSL raises."""
    import mospa.data.audio as audio
    import mospa.data.datamodule as dm
    import mospa.data.layout as layout

    def gt(*a, **k):
        raise AssertionError("heard mode read ground-truth audio or motion")

    for mod, name in ((audio, "load_ears"), (audio, "load_stereo"), (audio, "features_from_files"),
                      (layout, "load_motion"), (dm, "load_motion"), (dm, "load_sequence")):
        if hasattr(mod, name):
            monkeypatch.setattr(mod, name, gt)


def test_heard_sample_reads_no_ground_truth_and_writes_its_own_view(tiny_ckpt, tmp_path, monkeypatch, capsys):  # noqa: F811
    _no_ground_truth(monkeypatch)
    clip = tmp_path / "clip"
    clip.mkdir()
    sf.write(clip / "s.wav", _mono(1.5), SR)  # the only file in the folder: no ears, no track, no motion
    monkeypatch.chdir(clip)
    out = tmp_path / "h.npz"
    assert main(["sample", "--ckpt", str(tiny_ckpt), "--mono", "s.wav", "--source-world", "-1.5,1.6,1",
                 "--hop", "15", "--steps", "2", "--out", str(out)]) == 0
    z = np.load(out)
    t = len(z["motion"])
    assert t == 45 and z["ears"].shape == (2, t * 1024) and z["ears"].dtype == np.float32
    assert z["ear_pos"].shape == (t, 3) and z["ear_rot"].shape == (t, 3, 3) and str(z["renderer"]) == "spherical"
    assert list(z["hop_starts"]) == [0, 15, 30] and int(z["hop"]) == 15
    np.testing.assert_allclose(z["sound_source"], _own_view(z), atol=1e-3)
    assert z["ssl_fed"].shape == (t, 3)
    # the ears came from the generated head: frame 15's from frame 14's
    np.testing.assert_allclose(z["ear_pos"][15:30], np.repeat(z["joints"][14:15, 15], 15, 0), atol=1e-4)
    assert "heard mode" in capsys.readouterr().out


def test_world_mode_npz_holds_its_own_view_and_what_was_fed(tiny_ckpt, wavs, tmp_path):  # noqa: F811
    _, _, stereo = wavs
    out = tmp_path / "w.npz"
    assert main(["sample", "--ckpt", str(tiny_ckpt), "--stereo", str(stereo), "--source-world", "2,1.2,0.5",
                 "--hop", "10", "--steps", "2", "--out", str(out)]) == 0
    z = np.load(out)
    own = _own_view(z)
    np.testing.assert_allclose(z["sound_source"], own, atol=1e-3)
    # what was fed is kept apart: hop k was fed the view from the root of its frame before
    fed = z["ssl_fed"]
    assert fed.shape == own.shape and np.abs(fed[10:] - own[10:]).max() > 1e-6
    np.testing.assert_allclose(fed[10:20], np.repeat(own[9:10], 10, 0), atol=1e-3)


def test_input_dir_takes_heard_clips(tiny_ckpt, tmp_path, monkeypatch):  # noqa: F811
    _no_ground_truth(monkeypatch)
    folder, out = tmp_path / "in", tmp_path / "out"
    folder.mkdir()
    sf.write(folder / "a.wav", _mono(0.6, 2), SR)
    np.save(folder / "a_source.npy", np.array([1.0, 1.6, 1.0], np.float32))
    sf.write(folder / "b.wav", _mono(0.7, 3), SR)
    np.save(folder / "b_source.npy", np.linspace([-2, 1.6, 1], [2, 1.6, 1], 4).astype(np.float32))
    assert main(["sample", "--ckpt", str(tiny_ckpt), "--input-dir", str(folder), "--steps", "2",
                 "--out", str(out)]) == 0
    for clip, frames in (("a", 18), ("b", 21)):
        z = np.load(out / f"{clip}.npz")
        assert z["motion"].shape == (frames, 300) and z["ears"].shape == (2, frames * 1024)
        np.testing.assert_allclose(z["sound_source"], _own_view(z), atol=1e-3)
    np.testing.assert_allclose(np.load(out / "b.npz")["source_world"][[0, -1]], [[-2, 1.6, 1], [2, 1.6, 1]], atol=1e-5)


# ---------------------------------------------------------------- (e) refusals
def _heard(ckpt, mono, out, *extra):
    return ["sample", "--ckpt", ckpt, "--mono", mono, "--out", out, *extra]


def test_bad_mono_files_are_refused_before_loading(capsys, tmp_path, junk_ckpt):  # noqa: F811
    out = tmp_path / "o.npz"
    empty = tmp_path / "empty.wav"
    sf.write(empty, np.zeros(0, np.float32), SR)
    _refused(capsys, _heard(junk_ckpt, empty, out, "--source-world", "1,1.6,1"), "--mono", "empty.wav", "empty")
    cut = tmp_path / "cut.wav"
    sf.write(cut, np.zeros(SR * 4, np.float32), SR, subtype="PCM_16")
    cut.write_bytes(cut.read_bytes()[:2000])
    _refused(capsys, _heard(junk_ckpt, cut, out, "--source-world", "1,1.6,1"), "--mono", "cut.wav", "truncated")
    junk = tmp_path / "junk.wav"
    junk.write_bytes(np.random.default_rng(3).bytes(3000))
    _refused(capsys, _heard(junk_ckpt, junk, out, "--source-world", "1,1.6,1"), "--mono", "junk.wav", "cannot read")
    _refused(capsys, _heard(junk_ckpt, tmp_path / "nope.wav", out, "--source-world", "1,1.6,1"), "--mono", "nope.wav")
    assert not out.exists()


def test_sources_inside_the_body_and_wrong_combinations_are_refused(capsys, tmp_path, junk_ckpt, wavs):  # noqa: F811
    _, _, stereo = wavs
    mono = tmp_path / "m.wav"
    sf.write(mono, _mono(0.5), SR)
    out = tmp_path / "o.npz"
    for where in ("0,1.6,0.1", "0.1,0.3,0", "0,1.75,0"):  # at the head, in the belly, just above the head
        _refused(capsys, _heard(junk_ckpt, mono, out, "--source-world", where), "--source-world", "0.2 m")
    path = tmp_path / "p.npy"
    np.save(path, np.array([[0.05, 1.0, 0.0], [3.0, 1.0, 0.0]]))
    _refused(capsys, _heard(junk_ckpt, mono, out, "--source-path", path), "--source-path", "p.npy", "0.2 m")
    _refused(capsys, _heard(junk_ckpt, mono, out, "--source", "1,0,1"), "--mono", "--source-world")
    _refused(capsys, _heard(junk_ckpt, mono, out, "--source-world", "1,1.6,1", "--stereo", stereo), "--mono", "--stereo")
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--stereo", stereo, "--source-world", "1,1,1", "--renderer",
                      "kemar", "--out", out], "--renderer", "--mono")
    folder = tmp_path / "in"
    folder.mkdir()
    sf.write(folder / "c.wav", _mono(0.5), SR)
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--input-dir", folder, "--out", tmp_path / "od"],
             "c.wav", "c_source.npy")
    np.save(folder / "c_source.npy", np.zeros(3))
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--input-dir", folder, "--out", tmp_path / "od"],
             "c_source.npy", "0.2 m")
    assert not out.exists() and not (tmp_path / "od").exists()


def test_kemar_without_its_extra_is_one_line(capsys, tmp_path, junk_ckpt, monkeypatch):  # noqa: F811
    import mospa.synth.binaural as binaural

    def missing():
        raise ImportError("no slab")

    monkeypatch.setattr(binaural, "_import_slab", missing)
    mono = tmp_path / "m.wav"
    sf.write(mono, _mono(0.5), SR)
    _refused(capsys, _heard(junk_ckpt, mono, tmp_path / "o.npz", "--source-world", "1,1.6,1", "--renderer", "kemar"),
             "--renderer kemar", "mospa[hrtf]")


def test_stereo_mono_is_mixed_down_with_a_notice_and_runs(capsys, tmp_path, tiny_ckpt, wavs):  # noqa: F811
    _, _, stereo = wavs
    out = tmp_path / "o.npz"
    assert main(["sample", "--ckpt", str(tiny_ckpt), "--mono", str(stereo), "--source-world", "1,1.6,1",
                 "--steps", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    notice = [ln for ln in printed.splitlines() if "mixed down" in ln]
    assert len(notice) == 1 and "--mono" in notice[0] and "s.wav" in notice[0]
    assert np.load(out)["ears"].shape == (2, 30 * 1024)
