"""``mospa live``: audio consumed as it arrives, the closed SSL loop hop by hop, the browser view.

A tiny checkpoint (a 60-frame window, trained one epoch) keeps every hop a few tens of ms; the
loop's local track is checked against the generated motion with the plain numpy formula of
tests/test_world.py."""

from __future__ import annotations

import io
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
import torch

from fakesam import write_fake_sam
from helpers import numpy_local
from mospa.config import compose
from mospa.generation.live import SAMPLE_RATE, LiveSession, LiveView, file_chunks, pcm_chunks
from mospa.training.run import train

CHROMIUM = shutil.which("chromium")
WINDOW = 60
TINY = [
    "experiment=demo",
    "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64", "model.audio_hidden=32",
    "data.batch_size=2", "data.feature_parts=[mfcc,rms,active]", "data.extract_workers=1", f"data.window={WINDOW}",
    "diffusion.sample_steps=2", "train.sample_clips=0", "trainer.max_epochs=1", "trainer.enable_progress_bar=false",
    "trainer.deterministic=true", "trainer.log_every_n_steps=1",
]
SOURCE = np.array([1.5, 1.2, 0.5])


def check_closed_loop(motion: np.ndarray, fed: np.ndarray, source_world: np.ndarray, hop: int) -> int:
    """Every hop after the first is fed its world source seen from the generated root pose of
    the last frame before it; the first hop one held pose (a constant local position).
    Returns the hops checked."""
    m, f = motion.astype(np.float64), fed.astype(np.float64)
    frames = len(m)
    for h in range(hop, frames, hop):
        n = min(hop, frames - h)
        ref = numpy_local(source_world[h:h + n].astype(np.float64), np.repeat(m[h - 1:h, 75:81], n, 0),
                          np.repeat(m[h - 1:h, 0:3], n, 0))
        np.testing.assert_allclose(f[h:h + n], ref, rtol=1e-4, atol=1e-4, err_msg=f"hop at frame {h}")
    np.testing.assert_allclose(f[:hop], np.repeat(f[:1], min(hop, frames), axis=0), atol=1e-6)
    return len(range(hop, frames, hop))


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    # two torch threads on two shared, busy cores spin against each other (10x slower steps)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=4, n_val=2, n_test=2, seconds=8.5, sr=16000)
    run = tmp_path_factory.mktemp("trained")
    train(compose([*TINY, f"data.root={root}", f"run.dir={run}"]))
    return run / "checkpoints" / "last.ckpt"


@pytest.fixture(scope="module")
def module(ckpt):
    from mospa.generation.sample import load_checkpoint

    return load_checkpoint(ckpt)


def ears(seconds: float, seed: int = 0) -> np.ndarray:
    """(2, n) at 30720 Hz: silence, then a tone with clicks from 1 s on, louder on the left."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * SAMPLE_RATE))
    t = np.arange(n) / SAMPLE_RATE
    on = (t >= 1.0).astype(np.float32)
    y = 0.25 * np.sin(2 * np.pi * 440 * t) * on + 0.6 * on * (np.arange(n) % 7680 < 64)
    y = y + 0.005 * rng.standard_normal(n)
    return np.stack([y, 0.4 * y]).astype(np.float32)


@pytest.fixture(scope="module")
def wav(tmp_path_factory):
    path = tmp_path_factory.mktemp("audio") / "clip.wav"
    sf.write(path, ears(3.05).T, SAMPLE_RATE, subtype="FLOAT")
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _chromium(url: str, tmp: Path, *flags: str, timeout: float = 60) -> subprocess.CompletedProcess | None:
    """Headless chromium on ``url`` (as tests/test_report.py runs it); None when it hangs past
    ``timeout`` (its process group, started here, is killed)."""
    import signal

    tmp.mkdir(parents=True, exist_ok=True)
    base = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            "--disable-dev-shm-usage", "--mute-audio", f"--user-data-dir={tmp / 'profile'}"]
    proc = subprocess.Popen([*base, *flags, url], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "HOME": str(tmp)}, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def session(module, hop: int = 15, **kw) -> LiveSession:
    from mospa.generation.world import Hops

    return LiveSession(module, SOURCE, hops=Hops(hop=hop), steps=2, seed=3, **kw)


# ---------------------------------------------------------------------- the command
def test_live_cli_writes_the_clip_and_closes_the_loop(ckpt, wav, tmp_path, capsys):
    from mospa.cli import main

    out = tmp_path / "o.npz"
    assert main(["live", "--ckpt", str(ckpt), "--stereo", str(wav), "--source-world", "1.5,1.2,0.5", "--fast",
                 "--no-view", "--hop", "15", "--steps", "2", "--out", str(out)]) == 0
    z = np.load(out)
    frames = -(-int(round(3.05 * SAMPLE_RATE)) // 1024)  # 92: the last hop is 2 frames
    assert frames == 92
    assert z["motion"].shape == (frames, 300) and z["joints"].shape == (frames, 25, 3)
    assert z["poses"].shape == (frames, 55, 3) and z["sound_source"].shape == (frames, 3)
    assert np.isfinite(z["motion"]).all() and np.isfinite(z["sound_source"]).all()
    assert int(z["hop"]) == 15 and int(z["fps"]) == 30 and int(z["genre"]) == 1
    np.testing.assert_allclose(z["source_world"], np.tile(SOURCE, (frames, 1)), atol=1e-6)
    assert z["hop_frames"].tolist() == [[s, min(15, frames - s)] for s in range(0, frames, 15)]
    times = z["hop_times"]  # arrived, emitted, features_s, sampling_s
    assert (times[:, 1] >= times[:, 0]).all() and (times[:, 2:] > 0).all()
    # what was fed is ssl_fed; sound_source is the world source seen from the output's own body
    assert z["ssl_fed"].shape == (frames, 3) and np.isfinite(z["ssl_fed"]).all()
    assert check_closed_loop(z["motion"], z["ssl_fed"], z["source_world"], 15) == 6
    # the fed track turns with the body: not one constant local position
    assert np.ptp(z["ssl_fed"], axis=0).max() > 1e-4
    own = numpy_local(z["source_world"].astype(np.float64), z["motion"][:, 75:81].astype(np.float64),
                      z["motion"][:, 0:3].astype(np.float64))
    np.testing.assert_allclose(z["sound_source"], own, atol=1e-3)  # 1 mm
    assert np.abs(z["sound_source"][15:] - z["ssl_fed"][15:]).max() > 1e-4  # (fed one hop behind)
    assert "ears" not in z.files  # binaural mode: the ears were fed as given
    assert (tmp_path / "o.config.yaml").is_file()
    printed = capsys.readouterr()
    assert "7 hops of 15" in printed.out and "real-time factor" in printed.out
    assert "hop 6: frames 90-91" in printed.err


def test_a_file_is_played_at_its_own_pace(ckpt, tmp_path):
    """Without --fast each chunk arrives when the wall clock reaches its last sample."""
    from mospa.cli import main

    clock = [0.0]
    chunks = list(file_chunks(ears(0.5), chunk=4096, clock=lambda: clock[0],
                              sleep=lambda s: clock.__setitem__(0, clock[0] + s)))
    ends = np.cumsum([c.shape[1] for c, _ in chunks])
    np.testing.assert_allclose([t for _, t in chunks], ends / SAMPLE_RATE)
    assert all(t is None for _, t in file_chunks(ears(0.5), realtime=False))

    path = tmp_path / "one.wav"
    sf.write(path, ears(1.0).T, SAMPLE_RATE, subtype="FLOAT")
    t0 = time.perf_counter()
    assert main(["live", "--ckpt", str(ckpt), "--stereo", str(path), "--source-world", "0,1,2", "--no-view",
                 "--hop", "10", "--steps", "2", "--out", str(tmp_path / "o.npz")]) == 0
    assert time.perf_counter() - t0 >= 1.0
    z = np.load(tmp_path / "o.npz")
    arrived = z["hop_times"][:, 0]
    # hop k's last sample, (k + 1) * 10 frames in, arrives (k + 1) / 3 s after the start
    assert len(arrived) == 3
    np.testing.assert_allclose(arrived, [1 / 3, 2 / 3, 1.0], atol=0.2)
    np.testing.assert_allclose(np.diff(arrived), [1 / 3, 1 / 3], atol=0.12)


def test_streaming_equals_one_chunk(module):
    y = ears(2.6)
    whole = session(module)
    assert len(whole.feed(y)) == 5  # 78 frames arrived: hops 0..4 complete, the partial one waits
    whole.finish()
    rng = np.random.default_rng(1)
    cuts = np.cumsum(rng.integers(1, 3000, size=200))
    cuts = cuts[cuts < y.shape[1]]
    streamed = session(module)
    for piece in np.split(y, cuts, axis=1):
        streamed.feed(piece)
    streamed.finish()
    assert streamed.frames == whole.frames == 78
    np.testing.assert_array_equal(streamed.history, whole.history)
    np.testing.assert_array_equal(streamed.motion, whole.motion)
    np.testing.assert_array_equal(streamed.fed, whole.fed)
    assert [r.frames for r in streamed.records] == [15] * 5 + [3]
    # (and the seed matters: another one gives other motion)
    other = LiveSession(module, SOURCE, hops=whole.hops, steps=2, seed=4)
    other.feed(y)
    other.finish()
    assert not np.allclose(other.motion, whole.motion)


def test_causal_features_streamed_are_the_clips():
    """With the causal recipe the features of each hop's trailing buffer are the whole clip's
    (the default buffer, the hop plus 1.5 s, reaches back far enough); one of the hop plus 0.2 s
    does not (the 1-s running maximum of the dB references reaches further)."""
    from mospa.data.audio import extract_features, feature_dims, recipe_options
    from mospa.training.registry import build_module
    from mospa.generation.world import Hops

    cfg = compose([*TINY, "data.feature_parts=[mfcc,onset,rms]", "data.features.causal=true"])
    assert recipe_options(cfg.data).get("causal") is True
    torch.manual_seed(0)
    module = build_module(cfg, audio_dim=feature_dims(list(cfg.data.feature_parts))).eval()
    y = ears(13.0)
    y[:, int(6.5 * SAMPLE_RATE):int(7.5 * SAMPLE_RATE)] *= 8.0  # a loud second: the running maximum moves
    full = extract_features(y[0], y[1], SAMPLE_RATE, parts=list(cfg.data.feature_parts), **recipe_options(cfg.data))
    live = LiveSession(module, SOURCE, hops=Hops(hop=WINDOW), steps=1)
    assert live.buffer_frames == WINDOW + 45  # the hop + 1.5 s: what the recipe remembers
    live.feed(y)
    live.finish()
    np.testing.assert_allclose(live.history, full[:live.frames], rtol=1e-4, atol=1e-3)
    short = LiveSession(module, SOURCE, hops=Hops(hop=WINDOW), steps=1, buffer_frames=WINDOW + 6)
    short.feed(y)
    short.finish()
    assert np.abs(short.history - full[:short.frames]).max() > 0.1


@pytest.mark.slow
def test_stdin_pcm(ckpt, module, tmp_path):
    y = ears(2.0)
    pcm = (np.clip(y.T, -1, 1) * 32767).astype("<i2").tobytes()
    # in-process: a stream of odd-sized reads (a pipe's), exactly the samples
    reads = io.BytesIO(pcm)
    got = np.concatenate([c for c, _ in pcm_chunks(reads, read=777)], axis=1)
    np.testing.assert_allclose(got, np.clip(y, -1, 1), atol=2 / 32768)
    s = session(module)
    s.run(pcm_chunks(io.BytesIO(pcm)), threaded=True)
    assert s.frames == 60 and s.motion.shape == (60, 300) and np.isfinite(s.motion).all()
    # the command, PCM at 16 kHz piped into its stdin: resampled to 30720 Hz as it streams
    t16 = np.arange(32000) / 16000
    y16 = 0.3 * np.sin(2 * np.pi * 440 * t16) * (t16 > 0.5) * np.array([[1.0], [0.4]])
    pcm16 = (np.clip(y16.T, -1, 1) * 32767).astype("<i2").tobytes()
    out = tmp_path / "stdin.npz"
    res = subprocess.run([sys.executable, "-m", "mospa.cli", "live", "--ckpt", str(ckpt), "--stdin", "--rate", "16000",
                          "--source-world", "0,1.2,2", "--no-view", "--hop", "20", "--steps", "2", "--threads", "1",
                          "--out", str(out)], input=pcm16, capture_output=True, env=dict(os.environ), timeout=120)
    assert res.returncode == 0, res.stderr.decode()[-2000:]
    z = np.load(out)
    assert z["motion"].shape == (60, 300) and np.isfinite(z["motion"]).all()  # 2 s: 61440 samples, 60 frames
    check_closed_loop(z["motion"], z["ssl_fed"], z["source_world"], 20)


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize("flags, message", [
    (["--stereo", "nope.wav"], "--stereo nope.wav: audio file not found"),
    (["--stereo", "{wav}", "--left", "{wav}", "--right", "{wav}"], "--stereo S.wav, not both"),
    (["--stdin", "--stereo", "{wav}"], "either --stdin (raw PCM) or audio files"),
    ([], "give the audio: --stereo S.wav, --left L.wav --right R.wav, or --stdin"),
    (["--left", "{wav}"], "--left and --right are both needed"),
    (["--stereo", "{wav}", "--rate", "16000"], "--rate sets the sample rate of --stdin"),
    (["--stereo", "{wav}", "--source-world", "1,2"], "--source-world must be three finite numbers x,y,z"),
    (["--stereo", "{wav}", "--source-world", None], "give the source: --source-world x,y,z"),
    (["--stereo", "{wav}", "--hop", "61"], "--hop=61: choose 1..60 frames"),
    (["--stereo", "{wav}", "--hop", "0"], "--hop must be a whole number of frames >= 1"),
    (["--stereo", "{wav}", "--steps", "5000"], "--steps 5000: this checkpoint was trained with"),
    (["--stereo", "{wav}", "--genre", "loud"], "unknown genre 'loud'"),
])
def test_bad_input_is_named(ckpt, wav, tmp_path, capsys, flags, message):
    from mospa.cli import main

    argv = ["live", "--ckpt", str(ckpt), "--no-view", "--fast"]
    if "--source-world" not in flags:
        argv += ["--source-world", "1,1,1"]
    argv += [f.format(wav=wav) for f in flags if f is not None]
    if None in flags:
        argv.remove("--source-world")
    assert main(argv) == 1
    assert message in capsys.readouterr().err


def test_missing_files_and_the_missing_extra(ckpt, wav, tmp_path, capsys, monkeypatch):
    from mospa.cli import main

    assert main(["live", "--ckpt", str(tmp_path / "no.ckpt"), "--stereo", str(wav), "--source-world", "1,1,1",
                 "--no-view"]) == 1
    assert f"--ckpt {tmp_path / 'no.ckpt'}: checkpoint file not found" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "viser", None)  # as if the extra were not installed
    assert main(["live", "--ckpt", str(ckpt), "--stereo", str(wav), "--source-world", "1,1,1", "--fast"]) == 1
    err = capsys.readouterr().err
    assert "pip install 'mospa[live]'" in err and "--no-view" in err
    assert main(["live", "--ckpt", str(ckpt), "--stereo", str(wav), "--source-world", "1,1,1", "--fast",
                 "--no-view", "--out", str(tmp_path / "ok.npz")]) == 0  # the view is the only part that needs it


# ---------------------------------------------------------------------- the view
def test_dragging_the_source_moves_it_from_the_next_hop(module):
    view = LiveView(SOURCE, port=free_port())
    try:
        s = session(module, hop=15, view=view)
        y = ears(3.0)
        s.feed(y[:, :40 * 1024])  # hops 0 and 1 (frames 0..29)
        assert s.frames == 30
        moved = np.array([-2.0, 1.0, 1.5])
        view.drag_source(moved)  # through viser's handler of the client's gizmo message
        np.testing.assert_allclose(s.source, moved)
        np.testing.assert_allclose(view.gizmo.position, moved)
        assert view.src_text.value == "-2.00,1.00,1.50"
        s.feed(y[:, 40 * 1024:])
        s.finish()
        assert s.frames == 90
        np.testing.assert_allclose(s.sources[:30], np.tile(SOURCE, (30, 1)))
        np.testing.assert_allclose(s.sources[30:], np.tile(moved, (60, 1)))
        assert [r.source for r in s.records][1:3] == [tuple(SOURCE), tuple(moved)]
        check_closed_loop(s.motion, s.fed, s.sources, 15)
        # the hop after the drag hears the new position: R^T (s_new - p) from frame 29's pose
        m = s.motion.astype(np.float64)
        ref = numpy_local(moved, m[29, 75:81], m[29, 0:3])
        np.testing.assert_allclose(s.fed[30], ref, rtol=1e-4, atol=1e-4)
        assert np.linalg.norm(ref - numpy_local(SOURCE, m[29, 75:81], m[29, 0:3])) > 1.0
        # every emitted frame went to the view, played at 30 fps
        assert view.pushed == 90
        view.drain(timeout=10)
        assert view.played == 90 and view.queued == 0
        np.testing.assert_allclose(view.joints.points, s.motion[-1, 0:75].reshape(25, 3), atol=1e-2)  # float16
    finally:
        view.close()


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (make test installs it where apt is)")
@pytest.mark.slow
def test_view_page_in_headless_chromium(module, tmp_path):
    """The page as Chromium sees it: viser's client served and connected over its websocket,
    the scene drawn (the source's loud colour on screen), not a blank page."""
    from PIL import Image

    port = free_port()
    view = LiveView(SOURCE, port=port)
    connected = []
    view.server.on_client_connect(lambda client: connected.append(client.client_id))
    try:
        s = session(module, hop=15, view=view)
        s.feed(ears(1.2))  # two hops of frames to play, the level of a loud tone
        assert s.frames == 30
        view.drain(timeout=10)  # played out first: playback sets the level of each frame it plays
        view.set_level(1.0)
        html = urllib.request.urlopen(view.url, timeout=10).read().decode()
        assert "<html" in html.lower() and "<script" in html.lower()
        def drawn(shot) -> tuple[int, int, int]:
            """(colours, source-sphere pixels, joint pixels) of a screenshot."""
            img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
            scene = img[160:]  # below the GUI's top notices (the software-WebGL one has an orange bar)
            r, g, b = scene[..., 0], scene[..., 1], scene[..., 2]
            # the source sphere at full level: LOUD orange (255, 120, 0), by its hue (the software
            # renderer's lighting shades it from saturated to pale peach); the joints' blue
            span = r - b
            orange = (span > 60) & (g > b) & ((g - b) > 0.2 * span) & ((g - b) < 0.7 * span)
            return (len(np.unique(img.reshape(-1, 3), axis=0)), int(orange.sum()),
                    int(((b > r + 40) & (b > 150)).sum()))

        # headless chromium's WebGL screenshot hangs about 1 time in 8, and on a loaded machine
        # it can be taken before the scene is drawn: again, with more virtual time
        results, seen = [], None
        for attempt, budget in enumerate((8000, 15000, 25000)):
            shot = tmp_path / f"shot{attempt}.png"
            res = _chromium(view.url, tmp_path / f"try{attempt}", f"--screenshot={shot}", "--window-size=1280,720",  # the GUI panel (right) clear of the sphere
                            f"--virtual-time-budget={budget}", timeout=60)
            results.append(res)
            if res is None or res.returncode != 0 or not shot.is_file():
                continue
            seen = drawn(shot)
            if seen[1] > 20 and seen[2] > 20:
                break
        assert any(r is not None for r in results), "headless chromium hung three times"
        assert seen is not None, [r.stderr[-2000:] for r in results if r is not None]
        assert connected, "the page never opened viser's websocket"
        colours, sphere, joints = seen
        assert colours > 1
        assert sphere > 20, f"no source sphere on screen ({sphere} pixels)"
        assert joints > 20, f"no skeleton joints on screen ({joints} pixels)"
        assert view.played > 0
    finally:
        view.close()
