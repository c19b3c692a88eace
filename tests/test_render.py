"""mospa.media.render and ``mospa render``: videos read back with imageio-ffmpeg and Pillow."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import imageio_ffmpeg
import numpy as np
import pytest
import torch
from PIL import Image
from scipy.spatial.transform import Rotation

from mospa.body.skeleton import Skeleton
from mospa.cli import main
from mospa.data.motion import sam_to_vector
from mospa.media import MediaError, camera_limits, load_motion_file, loudness_from_audio, render_clip
from mospa.media.render import FrameDrawer, View, floor_grid
from mospa.generation.sample import write_motion_npz

SIZE = (160, 120)


def walking(frames: int = 40, fps: int = 30, seed: int = 0, speed: float = 1.0):
    """Axis-angle poses (T, 55, 3) and trans (T, 3) of a body swinging its legs and moving along +z."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    poses = 0.05 * rng.standard_normal((frames, 55, 3))
    poses[:, 0, 1] += 0.6 * np.sin(0.8 * t)
    poses[:, 1, 0] += 0.5 * np.sin(2 * np.pi * t)
    poses[:, 2, 0] -= 0.5 * np.sin(2 * np.pi * t)
    poses[:, 16, 2] -= 1.2
    poses[:, 17, 2] += 1.2
    trans = np.stack([0.4 * np.sin(t), np.full(frames, 1.25), speed * t], axis=1)
    return poses, trans


def fk(poses: np.ndarray, trans: np.ndarray) -> np.ndarray:
    return Skeleton.default().fk(torch.from_numpy(poses), torch.from_numpy(trans)).numpy()


def read_video(path):
    gen = imageio_ffmpeg.read_frames(str(path))
    meta = next(gen)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in gen]
    return meta, frames


def coloured(frame: np.ndarray) -> np.ndarray:
    """Mask of saturated pixels (the blue and red bones, the source), not the grey grid."""
    f = frame.astype(int)
    return (f.max(axis=2) - f.min(axis=2)) > 60


def test_mp4_has_every_frame_and_shows_the_motion(tmp_path):
    poses, trans = walking(45)
    joints = fk(poses, trans)
    out = render_clip(joints, tmp_path / "clip.mp4", source_world=np.array([1.0, 1.5, 2.0]),
                      caption="neutral · siren · 0012301", size=SIZE)
    assert out == tmp_path / "clip.mp4" and out.is_file()
    meta, frames = read_video(out)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert tuple(meta["size"]) == SIZE
    assert len(frames) == 45
    body = np.s_[: SIZE[1] - 20]  # above the clock
    first, last = frames[0][body].astype(float), frames[-1][body].astype(float)
    assert np.abs(first - last).mean() > 3.0  # the body moved 1.5 m (a still pose: < 0.1, below)
    assert frames[20].std() > 10  # not blank
    assert coloured(frames[20]).sum() > 50  # coloured bones and the source are drawn
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]  # no temporary left
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask  # shareable, not mkstemp's 0600


def test_a_still_pose_gives_identical_frames_apart_from_the_clock(tmp_path):
    poses, trans = walking(10)
    joints = np.repeat(fk(poses, trans)[:1], 10, axis=0)
    _, frames = read_video(render_clip(joints, tmp_path / "still.mp4", size=SIZE))
    body = np.s_[: SIZE[1] - 20]  # above the clock
    assert np.abs(frames[0][body].astype(float) - frames[9][body].astype(float)).mean() < 0.1  # codec noise only


def test_audio_becomes_a_stereo_aac_track(tmp_path):
    poses, trans = walking(30)
    sr = 30720
    n = sr  # one second: 30 frames
    tone = 0.3 * np.sin(2 * np.pi * 440 * np.arange(n) / sr)
    audio = np.stack([tone, 0.2 * tone])
    out = render_clip(fk(poses, trans), tmp_path / "a.mp4", audio=audio, sample_rate=sr, size=SIZE)
    meta, frames = read_video(out)
    assert len(frames) == 30
    assert meta.get("audio_codec") == "aac"
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(out)],
                           capture_output=True, text=True)
    audio_lines = [line for line in probe.stderr.splitlines() if "Audio:" in line]
    assert len(audio_lines) == 1 and "aac" in audio_lines[0] and "stereo" in audio_lines[0]
    silent = render_clip(fk(poses, trans), tmp_path / "b.mp4", size=SIZE)
    assert read_video(silent)[0].get("audio_codec") is None


def test_gif_fallback_without_imageio_ffmpeg(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import now raises ImportError
    poses, trans = walking(12)
    with pytest.warns(RuntimeWarning, match="imageio-ffmpeg"):
        out = render_clip(fk(poses, trans), tmp_path / "clip.mp4", size=SIZE)
    assert out == tmp_path / "clip.gif"
    assert not (tmp_path / "clip.mp4").exists()
    with Image.open(out) as im:
        assert im.format == "GIF" and im.size == SIZE
        assert im.n_frames == 12
        im.seek(6)
        assert np.asarray(im.convert("RGB")).std() > 10


def test_gif_by_extension_and_side_by_side_panels(tmp_path):
    poses, trans = walking(8)
    joints = fk(poses, trans)
    other = joints + np.array([0.0, 0.0, 0.0])
    other[:, 16:] += np.array([0.0, 0.3, 0.0])  # a different pose in the ground truth panel
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a .gif path is a choice, not a fallback: no warning
        single = render_clip(joints, tmp_path / "one.gif", size=SIZE)
    both = render_clip(joints, tmp_path / "two.gif", gt_joints=other, size=SIZE)
    with Image.open(single) as a, Image.open(both) as b:
        assert a.size == SIZE and b.size == (2 * SIZE[0], SIZE[1])
        assert a.n_frames == b.n_frames == 8
        frame = np.asarray(b.convert("RGB"))
    half = SIZE[0]
    left, right = coloured(frame[:, :half]), coloured(frame[:, half:])
    assert left.sum() > 30 and right.sum() > 30  # one skeleton in each panel
    assert (left != right).any()


def test_side_by_side_mp4_is_twice_as_wide(tmp_path):
    poses, trans = walking(6)
    j = fk(poses, trans)
    meta, frames = read_video(render_clip(j, tmp_path / "gt.mp4", gt_joints=j[::-1], size=SIZE))
    assert tuple(meta["size"]) == (2 * SIZE[0], SIZE[1]) and len(frames) == 6


def test_camera_limits_keep_every_joint_of_every_frame_in_view():
    rng = np.random.default_rng(3)
    view = View(azimuth=35.0, elevation=20.0)
    right, up, forward = view.basis()
    assert np.allclose([right @ right, up @ up, forward @ forward], 1.0)
    assert np.allclose([right @ up, right @ forward, up @ forward], 0.0, atol=1e-12)
    assert abs(right[1]) < 1e-12 and up[1] > 0  # level horizon, Y up on screen
    for aspect in (4 / 3, 2.0, 0.5):
        # a long wandering path plus a far source
        path = np.cumsum(rng.normal(0, 0.2, (300, 1, 3)) * [1, 0, 1], axis=0)
        joints = path + rng.normal(0, 0.5, (300, 25, 3)) + [0, 1, 0]
        source = np.array([[6.0, 2.0, -5.0]])
        pts = np.concatenate([joints.reshape(-1, 3), source])
        x0, x1, y0, y1 = camera_limits(pts, view, aspect=aspect)
        sx, sy = pts @ right, pts @ up  # the orthographic projection, computed here
        assert x0 < sx.min() and sx.max() < x1 and y0 < sy.min() and sy.max() < y1
        assert (x1 - x0) / (y1 - y0) == pytest.approx(aspect)
    with pytest.raises(MediaError):
        camera_limits(np.full((4, 3), np.nan))


def test_the_drawer_frames_both_motions_the_source_and_the_grid():
    poses, trans = walking(30, speed=3.0)
    a = fk(poses, trans)
    b = a + np.array([2.0, 0.0, -1.0])
    source = np.array([[-3.0, 1.0, 4.0]] * 30)
    d = FrameDrawer([a, b], source_world=source, size=SIZE, titles=("gen", "gt"))
    x0, x1, y0, y1 = d.limits
    right, up, _ = d.view.basis()
    grid = floor_grid(np.concatenate([a.reshape(-1, 3), b.reshape(-1, 3), source]), d.floor_y)
    for pts in (a.reshape(-1, 3), b.reshape(-1, 3), source, grid.reshape(-1, 3)):
        assert (pts @ right).min() >= x0 and (pts @ right).max() <= x1
        assert (pts @ up).min() >= y0 and (pts @ up).max() <= y1
    assert d.floor_y <= min(a[..., 1].min(), 0.0)
    frame = d.frame(5)
    assert frame.shape == (SIZE[1], 2 * SIZE[0], 3) and frame.dtype == np.uint8
    d.close()


def test_blitting_matches_a_full_redraw():
    poses, trans = walking(20)
    j = fk(poses, trans)
    fast = FrameDrawer([j], source_world=np.array([1.0, 1.0, 1.0]), loudness=np.linspace(0, 1, 20),
                       caption="c", size=SIZE, blit=True)
    slow = FrameDrawer([j], source_world=np.array([1.0, 1.0, 1.0]), loudness=np.linspace(0, 1, 20),
                       caption="c", size=SIZE, blit=False)
    for t in (0, 7, 19):
        diff = np.abs(fast.frame(t).astype(int) - slow.frame(t).astype(int))
        assert (diff > 40).mean() < 0.002  # the same picture (up to antialiasing order)


def test_the_source_marker_grows_with_loudness():
    poses, trans = walking(3)
    j = np.repeat(fk(poses, trans)[:1], 3, axis=0)

    def warm(frame):  # the gold star and the orange ring
        f = frame.astype(int)
        return ((f[..., 0] > 200) & (f[..., 2] < 120) & (f[..., 1] > 90)).sum()

    d = FrameDrawer([j], source_world=np.array([1.5, 1.0, 0.0]), loudness=np.array([0.0, 1.0, 0.5]), size=(320, 240))
    quiet, loud, mid = (warm(d.frame(t)) for t in range(3))
    assert quiet < mid < loud and loud > 2 * quiet
    const = FrameDrawer([j], source_world=np.array([1.5, 1.0, 0.0]), size=(320, 240))
    assert warm(const.frame(0)) == warm(const.frame(2)) > 0  # no audio: one size throughout


def test_loudness_follows_the_rms_of_both_ears():
    sr, fps = 3000, 30
    hop = sr // fps
    n = 60 * hop
    x = np.zeros((2, n))
    x[:, 30 * hop:] = 0.5 * np.sign(np.sin(np.arange(30 * hop) * 0.3))  # silence, then a loud square wave
    x[1, 30 * hop:] *= 0.5
    lo = loudness_from_audio(x, sr, 70, fps)
    assert lo.shape == (70,)
    assert np.all(lo[:30] == 0) and np.all(lo[60:] == 0)  # silence, and past the end
    assert np.allclose(lo[31:59], 1.0, atol=1e-6)
    # a quieter frame: -20 dB is halfway in the 40-dB range, by the hand-computed RMS
    y = x.copy()
    y[:, 45 * hop:46 * hop] *= 0.1
    lo2 = loudness_from_audio(y, sr, 60, fps)
    rms = np.sqrt((y[:, 45 * hop:46 * hop] ** 2).mean())
    peak = np.sqrt((y[:, 40 * hop:41 * hop] ** 2).mean())
    assert lo2[45] == pytest.approx(1 + 20 * np.log10(rms / peak) / 40, abs=1e-9)
    assert lo2[45] == pytest.approx(0.5, abs=1e-6)
    ramp = np.linspace(0, 1, n)[None] * np.sin(np.arange(n) * 0.7)[None]
    assert np.all(np.diff(loudness_from_audio(ramp, sr, 60, fps)) >= -1e-9)
    assert not loudness_from_audio(np.zeros((2, n)), sr, 60, fps).any()
    with pytest.raises(MediaError):
        loudness_from_audio(np.zeros((3, 10)), sr, 5)


def write_sam(root, seq_id="0012301", frames=48, fps=120, seed=0):
    """A SAM-release-style sequence (120 fps, local SSL) with audio.txt beside motion/."""
    poses, trans = walking(frames, fps=fps, seed=seed)
    ssl = np.tile([0.5, 0.3, 2.0], (frames, 1))
    (root / "motion").mkdir(parents=True, exist_ok=True)
    np.savez(root / "motion" / f"{seq_id}.npz", poses=poses.astype(np.float32), trans=trans.astype(np.float32),
             betas=np.zeros(300, np.float32), sound_source=ssl.astype(np.float32))
    (root / "audio.txt").write_text("001 siren\n")
    return root / "motion" / f"{seq_id}.npz", poses, trans, ssl


def test_load_sam_file_downsamples_and_puts_the_source_in_the_world(tmp_path):
    path, poses, trans, ssl = write_sam(tmp_path)
    clip = load_motion_file(path)
    p30, t30 = poses[::4].astype(np.float32).astype(np.float64), trans[::4].astype(np.float32).astype(np.float64)
    ref = fk(p30, t30)
    assert clip["joints"].shape == (12, 25, 3) and clip["fps"] == 30
    assert np.allclose(clip["joints"], ref, atol=1e-5)
    world = Rotation.from_rotvec(p30[:, 0]).apply(ssl[::4]) + ref[:, 0]
    assert np.allclose(clip["source_world"], world, atol=1e-5)
    assert clip["genre"] == "neutral" and clip["scene"] == "siren" and clip["id"] == "0012301"
    assert clip["caption"] == "neutral · siren · 0012301"
    assert clip["hand_poses"].shape == (12, 30, 3)


def test_load_300d_npy_uses_the_vectors_positions(tmp_path):
    poses, trans = walking(20)
    vec = sam_to_vector(poses, trans, Skeleton.default(), src_fps=30)
    np.save(tmp_path / "m.npy", vec)
    clip = load_motion_file(tmp_path / "m.npy")
    assert np.allclose(clip["joints"], vec[:, :75].reshape(20, 25, 3))
    assert clip["source_world"] is None and clip["rotmats"].shape == (20, 25, 3, 3)


def test_bad_inputs_raise_media_error_naming_the_file(tmp_path):
    poses, trans = walking(5)
    with pytest.raises(MediaError, match="nothere.npz"):
        load_motion_file(tmp_path / "nothere.npz")
    np.savez(tmp_path / "notrans.npz", poses=poses)
    with pytest.raises(MediaError, match=r"notrans\.npz.*trans"):
        load_motion_file(tmp_path / "notrans.npz")
    np.savez(tmp_path / "nokeys.npz", something=np.zeros(3))
    with pytest.raises(MediaError, match=r"nokeys\.npz.*poses"):
        load_motion_file(tmp_path / "nokeys.npz")
    np.save(tmp_path / "wrong.npy", np.zeros((10, 299)))
    with pytest.raises(MediaError, match=r"wrong\.npy.*\(10, 299\)"):
        load_motion_file(tmp_path / "wrong.npy")
    np.savez(tmp_path / "badtrans.npz", poses=poses, trans=trans[:3])
    with pytest.raises(MediaError, match=r"badtrans\.npz.*'trans'"):
        load_motion_file(tmp_path / "badtrans.npz")
    with pytest.raises(MediaError, match=r"out\.mp4.*\(5, 24, 3\)"):
        render_clip(np.zeros((5, 24, 3)), tmp_path / "out.mp4")
    assert not (tmp_path / "out.mp4").exists()


def test_a_failure_while_encoding_leaves_nothing_behind(tmp_path, monkeypatch):
    out = tmp_path / "clip.mp4"
    out.write_bytes(b"old video")
    poses, trans = walking(10)
    real = FrameDrawer.frame_rgba

    def failing(self, t):
        if t == 5:
            raise RuntimeError("boom")
        return real(self, t)

    monkeypatch.setattr(FrameDrawer, "frame_rgba", failing)
    with pytest.raises(Exception, match="boom"):
        render_clip(fk(poses, trans), out, size=SIZE)
    assert out.read_bytes() == b"old video"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_cli_renders_a_sampled_file_with_ground_truth_and_audio(tmp_path, capsys):
    import soundfile as sf

    poses, trans = walking(24)
    vec = sam_to_vector(poses, trans, Skeleton.default(), src_fps=30)
    ssl = np.tile([1.0, 0.2, 1.5], (24, 1)).astype(np.float32)
    sample = write_motion_npz(tmp_path / "0012302.npz", vec, ssl, 2)
    gt = write_motion_npz(tmp_path / "gt.npz", vec[::-1].copy(), ssl, 2)
    sr = 16000
    for ear in "lr":
        sf.write(tmp_path / f"0012302_{ear}.wav", 0.2 * np.sin(np.arange(sr) * 0.1).astype(np.float32), sr)
    out = tmp_path / "v.mp4"
    rc = main(["render", str(sample), "--gt", str(gt), "--out", str(out), "--audio-dir", str(tmp_path),
               "--size", "160x120"])
    assert rc == 0
    assert "wrote" in capsys.readouterr().out
    meta, frames = read_video(out)
    assert len(frames) == 24 and tuple(meta["size"]) == (320, 120) and meta.get("audio_codec") == "aac"

    out2 = tmp_path / "c.gif"
    assert main(["render", str(sample), "--out", str(out2), "--caption", "hello", "--size", "160x120",
                 "--fps", "15"]) == 0
    with Image.open(out2) as im:
        assert im.n_frames == 12  # 24 frames at 30 fps -> 12 at 15 fps, same duration

    rc = main(["render", str(tmp_path / "missing.npz"), "--out", str(tmp_path / "x.mp4")])
    err = capsys.readouterr().err
    assert rc == 2 and "missing.npz" in err
    rc = main(["render", str(sample), "--out", str(tmp_path / "x.mp4"), "--audio-dir", str(tmp_path / "none")])
    assert rc == 2 and "0012302_l.wav" in capsys.readouterr().err
    assert not (tmp_path / "x.mp4").exists()
