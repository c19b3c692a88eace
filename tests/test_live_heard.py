"""``mospa live --mono``: a mono sound heard through the generated head, hop by hop (issue 23).

The record of a live heard session is proved by replaying it: :func:`mospa.generation.heard.rerender_ears`
renders every hop again from the npz's own motion and recorded render poses, and must give the
ears that were fed. The untrained tiny checkpoint of tests/test_bad_input.py keeps every hop a
few tens of ms."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import soundfile as sf
from scipy.spatial.transform import Rotation

from helpers import one_thread  # noqa: F401  (autouse fixture)
from mospa.body.skeleton import Skeleton
from mospa.cli import main
from mospa.generation.heard import head_pose, read_mono, rerender_ears
from mospa.generation.live import SAMPLE_RATE, LiveSession, pcm_chunks
from test_bad_input import _refused, junk_ckpt, tiny_ckpt, wavs  # noqa: F401  (fixtures)

SR = SAMPLE_RATE
LEFT_FRONT = np.array([1.5, 1.6, 1.0])  # +x: the character's left at its start


def _tone(seconds: float, seed: int = 0) -> np.ndarray:
    """A tone with noise bursts: something for the renderer's ITD and head shadow to act on."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(seconds * SR))) / SR
    y = 0.2 * np.sin(2 * np.pi * 440 * t) + 0.2 * rng.standard_normal(len(t)) * (np.sin(2 * np.pi * 1.5 * t) > 0)
    return y.astype(np.float32)


def _replay(z, mono: np.ndarray, source_world=None) -> np.ndarray:
    """The npz's ears re-rendered from its own motion and recorded render poses."""
    sw = z["source_world"] if source_world is None else source_world
    return rerender_ears(mono, np.asarray(sw)[None], z["ear_pos"][None], z["ear_rot"][None], list(z["hop_starts"]),
                         motion=z["motion"][None], skeleton=Skeleton.default(),
                         buffer_frames=int(z["buffer_frames"]), lookahead=int(z["lookahead"]),
                         renderer=str(z["renderer"]))[0]


def _own_view(z) -> np.ndarray:
    """R_root^T (s - p_root) from the npz's own poses / trans, with scipy and numpy only."""
    rot = Rotation.from_rotvec(z["poses"][:, 0].astype(np.float64)).as_matrix()
    p = z["trans"].astype(np.float64) + Skeleton.default().rest_joints.numpy()[0]
    return np.einsum("tji,tj->ti", rot, z["source_world"].astype(np.float64) - p)


def _no_ground_truth(monkeypatch):
    """Every reader of recorded ears or ground-truth motion / SSL raises (heard mode reads none)."""
    import mospa.data.audio as audio
    import mospa.data.datamodule as dm
    import mospa.data.layout as layout

    def gt(*a, **k):
        raise AssertionError("live heard mode read binaural audio or ground truth")

    for mod, name in ((audio, "load_ears"), (audio, "load_stereo"), (audio, "features_from_files"),
                      (layout, "load_motion"), (dm, "load_motion"), (dm, "load_sequence")):
        if hasattr(mod, name):
            monkeypatch.setattr(mod, name, gt)


@pytest.fixture(scope="module")
def module(tiny_ckpt):  # noqa: F811
    from mospa.generation.sample import load_checkpoint

    return load_checkpoint(tiny_ckpt)


def _session(module, **kw) -> LiveSession:
    from mospa.generation.world import Hops

    return LiveSession(module, kw.pop("source", LEFT_FRONT), hops=Hops(hop=15), steps=2, seed=3, mono=True, **kw)


# ---------------------------------------------------------------------- the command
def test_live_heard_file_replays_from_its_record_and_reads_no_ears(tiny_ckpt, tmp_path, monkeypatch, capsys):  # noqa: F811
    _no_ground_truth(monkeypatch)
    folder = tmp_path / "clip"
    folder.mkdir()
    sf.write(folder / "s.wav", _tone(1.5), SR)  # the only file: no ears, no SSL track, no motion
    monkeypatch.chdir(folder)
    out = tmp_path / "h.npz"
    assert main(["live", "--ckpt", str(tiny_ckpt), "--mono", "s.wav", "--source-world", "1.5,1.6,1", "--fast",
                 "--no-view", "--hop", "15", "--steps", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr()
    assert "heard mode" in printed.out and "rendering the ears" in printed.out
    z = np.load(out)
    t = len(z["motion"])
    assert t == 45 and z["ears"].shape == (2, t * 1024) and z["ears"].dtype == np.float32
    assert list(z["hop_starts"]) == [0, 15, 30] and int(z["hop"]) == 15 and str(z["renderer"]) == "spherical"
    assert z["ear_pos"].shape == (t, 3) and z["ear_rot"].shape == (t, 3, 3) and len(z["hop_render_s"]) == 3
    # the record is honest: replayed from the npz's own motion, the render poses give the ears fed
    mono = read_mono(folder / "s.wav")
    np.testing.assert_allclose(_replay(z, mono), z["ears"], atol=1e-5)
    assert np.abs(z["ears"]).max() > 1e-2
    # ... and the replay can tell: every frame heard from its own head instead gives other ears
    hp, hr = head_pose(z["motion"].astype(np.float64))
    other = rerender_ears(mono, z["source_world"][None], hp[None], hr[None], list(z["hop_starts"]),
                          motion=z["motion"][None], buffer_frames=int(z["buffer_frames"]),
                          lookahead=int(z["lookahead"]))[0]
    assert np.abs(other - z["ears"]).max() > 1e-4
    # hop 0 is heard from the initial standing pose: the source on the left is louder on the left
    rms = np.sqrt(np.mean(np.square(z["ears"][:, :15 * 1024], dtype=np.float64), axis=1))
    assert rms[0] > 1.2 * rms[1]
    np.testing.assert_allclose(z["ear_pos"][:15], np.tile([0.0, 1.61, 0.0], (15, 1)), atol=1e-6)
    # later hops from the generated head: frame 15's ears from frame 14's head (the held pose)
    np.testing.assert_allclose(z["ear_pos"][15:30], np.repeat(z["joints"][14:15, 15], 15, 0), atol=1e-4)
    # sound_source: the world source seen from the output's own body (to 1 mm); ssl_fed: what was fed
    np.testing.assert_allclose(z["source_world"], np.tile(LEFT_FRONT, (t, 1)), atol=1e-6)
    np.testing.assert_allclose(z["sound_source"], _own_view(z), atol=1e-3)
    assert z["ssl_fed"].shape == (t, 3) and np.abs(z["ssl_fed"][15:] - z["sound_source"][15:]).max() > 1e-4


def test_live_heard_source_path_follows_the_path(tiny_ckpt, tmp_path):  # noqa: F811
    mono = tmp_path / "m.wav"
    sf.write(mono, _tone(1.2, 1), SR)
    path = tmp_path / "p.npy"
    np.save(path, np.array([[-2.0, 1.6, 1.0], [2.0, 1.6, 1.0]]))  # walks past in front, right to left
    out = tmp_path / "p.npz"
    assert main(["live", "--ckpt", str(tiny_ckpt), "--mono", str(mono), "--source-path", str(path), "--fast",
                 "--no-view", "--hop", "12", "--steps", "2", "--out", str(out)]) == 0
    z = np.load(out)
    t = len(z["motion"])
    assert t == 36
    np.testing.assert_allclose(z["source_world"], np.linspace([-2, 1.6, 1], [2, 1.6, 1], t), atol=1e-5)
    np.testing.assert_allclose(_replay(z, read_mono(mono)), z["ears"], atol=1e-5)
    # held at its start instead, the same poses give other ears: the render followed the path
    held = np.tile(z["source_world"][:1], (t, 1))
    assert np.abs(_replay(z, read_mono(mono), held) - z["ears"]).max() > 1e-3
    np.testing.assert_allclose(z["sound_source"], _own_view(z), atol=1e-3)


@pytest.mark.slow
def test_live_stdin_mono_raw_pcm(tiny_ckpt, tmp_path):  # noqa: F811
    y = _tone(2.0, 2)
    pcm = (np.clip(y, -1, 1) * 32767).astype("<i2")
    # in-process: mono PCM of odd-sized reads comes out as (1, n) at 30720 Hz
    import io

    got = np.concatenate([c for c, _ in pcm_chunks(io.BytesIO(pcm.tobytes()), read=777, channels=1)], axis=1)
    assert got.shape == (1, len(y))
    np.testing.assert_array_equal(got[0], pcm.astype(np.float32) / 32768.0)
    out = tmp_path / "stdin.npz"
    res = subprocess.run([sys.executable, "-m", "mospa.cli", "live", "--ckpt", str(tiny_ckpt), "--stdin", "--mono",
                          "--source-world", "-1.5,1.6,1", "--no-view", "--hop", "20", "--steps", "2",
                          "--threads", "1", "--out", str(out)], input=pcm.tobytes(), capture_output=True,
                         env=dict(os.environ), timeout=180)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    z = np.load(out)
    assert z["motion"].shape == (60, 300) and np.isfinite(z["motion"]).all()  # 61440 samples: 60 frames
    assert z["ears"].shape == (2, 60 * 1024) and list(z["hop_starts"]) == [0, 20, 40]
    np.testing.assert_allclose(_replay(z, got[0]), z["ears"], atol=1e-5)
    rms = np.sqrt(np.mean(np.square(z["ears"][:, :20 * 1024], dtype=np.float64), axis=1))
    assert rms[1] > 1.2 * rms[0]  # a source on the right (-x) at the start: the right ear louder
    np.testing.assert_allclose(z["sound_source"], _own_view(z), atol=1e-3)


def test_stereo_file_as_mono_is_mixed_down_with_one_notice(tiny_ckpt, wavs, tmp_path, capsys):  # noqa: F811
    _, _, stereo = wavs
    out = tmp_path / "o.npz"
    assert main(["live", "--ckpt", str(tiny_ckpt), "--mono", str(stereo), "--source-world", "1,1.6,1", "--fast",
                 "--no-view", "--steps", "2", "--out", str(out)]) == 0
    notice = [ln for ln in capsys.readouterr().out.splitlines() if "mixed down" in ln]
    assert len(notice) == 1 and "--mono" in notice[0] and "s.wav" in notice[0]
    assert np.load(out)["ears"].shape == (2, 30 * 1024)


# ---------------------------------------------------------------------- the session
def test_heard_session_streams_as_one_chunk_and_hears_the_drag(module):
    y = _tone(2.0, 4)
    whole = _session(module)
    whole.feed(y)
    whole.finish()
    streamed = _session(module)
    cuts = np.cumsum(np.random.default_rng(5).integers(1, 4000, size=100))
    for piece in np.split(y[None], cuts[cuts < len(y)], axis=1):
        streamed.feed(piece)
    streamed.finish()
    assert streamed.frames == whole.frames == 60
    np.testing.assert_array_equal(streamed.ears, whole.ears)
    np.testing.assert_array_equal(streamed.motion, whole.motion)
    # hop 2's features are those of its whole buffer rendered from the generated heads before the
    # hop (frames first..29) and frame 29's head from then on (what the replay of the new frames'
    # ears cannot see: those hear only the held pose)
    from mospa.data.audio import extract_features
    from mospa.generation.heard import hop_span, hop_track, render_hop
    from mospa.synth.binaural import render_binaural

    first, lo, hi = hop_span(30, 45, whole.buffer_frames, whole.lookahead)
    assert first < 30 - 5  # the buffer reaches back before the hop
    hp, hr = head_pose(whole.motion.astype(np.float64), module.skeleton)
    src = np.tile(LEFT_FRONT, (200, 1))

    def hop2_features(done_in_track: int) -> np.ndarray:
        pos, rot = hop_track(hp, hr, hp[29], hr[29], first, done_in_track, hi)
        seg = render_hop(render_binaural, y, src, pos, rot, first, lo, hi)
        feats = extract_features(seg[0], seg[1], SR, parts=whole.parts, fps=30, **whole.recipe)
        return feats[30 - first:45 - first]

    np.testing.assert_allclose(hop2_features(30), whole.history[30:45], rtol=1e-4, atol=1e-4)
    assert np.abs(hop2_features(first) - whole.history[30:45]).max() > 1e-3  # all held: other features
    with pytest.raises(Exception, match="MONO"):
        _session(module).feed(np.zeros((2, 100), np.float32))
    # a drag between hops: the hop after it is heard (and fed) from the new place
    dragged = _session(module)
    dragged.feed(y[:30 * 1024])  # hops 0 and 1
    assert dragged.frames == 30
    moved = np.array([-2.0, 1.6, 0.5])
    dragged.set_source(moved)
    dragged.feed(y[30 * 1024:])
    dragged.finish()
    np.testing.assert_allclose(dragged.sources[30:], np.tile(moved, (30, 1)))
    np.testing.assert_array_equal(dragged.ears[:, :29 * 1024], whole.ears[:, :29 * 1024])
    assert np.abs(dragged.ears[:, 30 * 1024:] - whole.ears[:, 30 * 1024:]).max() > 1e-3
    # the replay from the record agrees, except the last frame before the drag (its render
    # interpolated toward the source it knew then, the old one)
    hp, hr = head_pose(dragged.motion.astype(np.float64), module.skeleton)
    again = rerender_ears(y, dragged.sources[None], dragged.ear_pos[None], dragged.ear_rot[None], dragged.hop_starts,
                          head_pos=hp[None], head_rot=hr[None], buffer_frames=dragged.buffer_frames,
                          lookahead=dragged.lookahead)[0]
    keep = np.r_[0:29 * 1024, 30 * 1024:60 * 1024]
    np.testing.assert_allclose(again[:, keep], dragged.ears[:, keep], atol=1e-5)


# ---------------------------------------------------------------------- refusals, before the checkpoint loads
def _live(ckpt, *flags):
    return ["live", "--ckpt", ckpt, "--no-view", "--fast", *flags]


def test_refusals_before_the_checkpoint_loads(capsys, tmp_path, junk_ckpt, wavs):  # noqa: F811
    left, right, stereo = wavs
    mono = tmp_path / "m.wav"
    sf.write(mono, _tone(0.5), SR)
    src = ("--source-world", "1,1.6,1")
    _refused(capsys, _live(junk_ckpt, "--mono", mono, "--stereo", stereo, *src), "--mono", "--stereo")
    _refused(capsys, _live(junk_ckpt, "--mono", mono, "--left", left, "--right", right, *src), "--mono", "--left")
    _refused(capsys, _live(junk_ckpt, "--stdin", "--mono", mono, *src), "--stdin", "--mono")
    _refused(capsys, _live(junk_ckpt, "--mono", *src), "--mono", "--stdin")
    empty = tmp_path / "empty.wav"
    sf.write(empty, np.zeros(0, np.float32), SR)
    _refused(capsys, _live(junk_ckpt, "--mono", empty, *src), "--mono", "empty.wav", "empty")
    junk = tmp_path / "junk.wav"
    junk.write_bytes(np.random.default_rng(3).bytes(3000))
    _refused(capsys, _live(junk_ckpt, "--mono", junk, *src), "--mono", "junk.wav", "cannot read")
    cut = tmp_path / "cut.wav"
    sf.write(cut, np.zeros(SR * 4, np.float32), SR, subtype="PCM_16")
    cut.write_bytes(cut.read_bytes()[:2000])
    _refused(capsys, _live(junk_ckpt, "--mono", cut, *src), "--mono", "cut.wav", "truncated")
    _refused(capsys, _live(junk_ckpt, "--mono", tmp_path / "nope.wav", *src), "--mono", "nope.wav", "not found")
    _refused(capsys, _live(junk_ckpt, "--mono", mono, "--source-world", "0,1.6,0.1"), "--source-world", "0.2 m")
    _refused(capsys, _live(junk_ckpt, "--stereo", stereo, *src, "--renderer", "spherical"), "--renderer", "--mono")
    _refused(capsys, _live(junk_ckpt, "--mono", mono, *src, "--source-path", tmp_path / "p.npy"),
             "--source-world", "--source-path", "not both")
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 2)))
    _refused(capsys, _live(junk_ckpt, "--mono", mono, "--source-path", bad), "--source-path", "bad.npy", "(N, 3)")


def test_kemar_without_its_extra_is_refused_before_loading(capsys, tmp_path, junk_ckpt, monkeypatch):  # noqa: F811
    import mospa.synth.binaural as binaural

    def missing():
        raise ImportError("no slab")

    monkeypatch.setattr(binaural, "_import_slab", missing)
    mono = tmp_path / "m.wav"
    sf.write(mono, _tone(0.5), SR)
    _refused(capsys, _live(junk_ckpt, "--mono", mono, "--source-world", "1,1.6,1", "--renderer", "kemar"),
             "--renderer kemar", "mospa[hrtf]")

