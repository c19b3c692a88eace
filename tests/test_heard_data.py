"""The data heard mode needs: the synthetic set's heard/ side folder, its loader and window
loader, the SAM approximation, the renderer choice (spherical / KEMAR)."""

from __future__ import annotations

import json
import shutil
import sys

import numpy as np
import pytest
import soundfile as sf
import torch
from fakesam import write_fake_sam
from helpers import kemar_available

from mospa.body.rotations import axis_angle_to_matrix, sixd_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.config import compose
from mospa.data.heard_sources import SAM_LABEL, heard_source, heard_window
from mospa.data.layout import check_dataset, fingerprint, index_dataset
from mospa.data.motion import ROOT_POS, ROOT_ROT, world_to_local_ssl
from mospa.synth import binaural as B
from mospa.synth import generate as G

SR = 30720
GENRE_MAP = {"0": "dull", "1": "neutral", "2": "sensitive"}
HEAD = 15  # head joint of the first 25 SMPL-X joints
LSB = 1.0 / 32768


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("heard_synth")
    G.generate_dataset(root, sequences=6, seed=11, workers=1, progress=False)
    return root


def _ids(root):
    return [s.id for split in ("train", "val", "test") for s in index_dataset(root, GENRE_MAP)[split]]


def _head_pose(motion_path):
    """The head joint's world pose from the written npz, FK through the default skeleton (the
    body the generator uses), as render_sequence takes it from generate_motion."""
    z = np.load(motion_path)
    rot = axis_angle_to_matrix(torch.from_numpy(z["poses"][:, :25].astype(np.float64)))
    joints, glob = Skeleton.default().fk_matrices(rot, torch.from_numpy(z["trans"].astype(np.float64)),
                                                  return_global=True)
    return joints[:, HEAD].numpy(), glob[:, HEAD].numpy(), joints[:, 0].numpy(), glob[:, 0].numpy()


def _ears(root, seq_id):
    return np.stack([sf.read(str(root / "audio" / f"{seq_id}_{e}.wav"), dtype="float64")[0] for e in "lr"])


def _rerender(root, seq_id, render=B.render_binaural):
    mono, sr = sf.read(str(root / "heard" / f"{seq_id}_mono.wav"), dtype="float32")
    path = np.load(root / "heard" / f"{seq_id}_source.npy")
    head_pos, head_rot, _, _ = _head_pose(root / "motion" / f"{seq_id}.npz")
    return render(mono, sr, B.to_local(path, head_pos, head_rot), fps=G.MOTION_FPS)


# ------------------------------------------------------------------ the side folder
def test_side_folder_has_one_mono_and_one_path_per_sequence(synth):
    ids = _ids(synth)
    heard = synth / "heard"
    names = sorted(p.name for p in heard.iterdir())
    assert names == sorted([f"{i}_mono.wav" for i in ids] + [f"{i}_source.npy" for i in ids] + ["README.md", "heard.json"])
    assert "heard/" in (heard / "README.md").read_text()
    meta = json.loads((heard / "heard.json").read_text())
    assert meta["sample_rate"] == SR and meta["motion_fps"] == 120 and meta["renderer"] == "spherical"
    assert set(meta["items"]) == set(ids)
    top = json.loads((synth / "synthetic.json").read_text())
    assert top["version"] == G.SYNTH_VERSION and top["renderer"] == "spherical"
    for i in ids:
        info = sf.info(str(heard / f"{i}_mono.wav"))
        assert info.channels == 1 and info.samplerate == SR and info.subtype == "FLOAT"
        assert info.frames == sf.info(str(synth / "audio" / f"{i}_l.wav")).frames
        path = np.load(heard / f"{i}_source.npy")
        assert path.dtype == np.float32 and path.shape == (np.load(synth / "motion" / f"{i}.npz")["trans"].shape[0], 3)


def test_mono_and_path_rerender_the_written_ears(synth):
    """The strongest check: the mono at the recorded path through the ground-truth head gives
    the ears as written, to PCM_16 tolerance (level included)."""
    for i in _ids(synth):
        ears = _ears(synth, i)
        again = _rerender(synth, i)
        assert again.shape == ears.shape
        assert np.abs(again - ears).max() <= 2 * LSB, i
        assert np.abs(ears).max() > 100 * LSB  # not a silent pair that agrees trivially


def test_path_is_the_npz_sound_source_in_the_world(synth):
    for i in _ids(synth)[:3]:
        path = np.load(synth / "heard" / f"{i}_source.npy").astype(np.float64)
        _, _, pelvis, pelvis_rot = _head_pose(synth / "motion" / f"{i}.npz")
        local = world_to_local_ssl(path, pelvis_rot, pelvis)
        np.testing.assert_allclose(local, np.load(synth / "motion" / f"{i}.npz")["sound_source"], atol=1e-4)


def test_clipped_ears_keep_the_mono_at_their_level(tmp_path, monkeypatch):
    """When the ears are peak-normalised, the mono carries the same factor (and heard.json
    records it), so the re-render still matches."""
    real = G._render_ears
    monkeypatch.setattr(G, "_render_ears", lambda r, m, p: 40.0 * real(r, m, p))
    root = G.generate_dataset(tmp_path / "loud", sequences=3, seed=2, workers=1, progress=False)
    gains = {k: v["ear_gain"] for k, v in json.loads((root / "heard" / "heard.json").read_text())["items"].items()}
    assert all(g < 1.0 for g in gains.values())
    for i, g in gains.items():
        ears = _ears(root, i)
        assert np.abs(ears).max() == pytest.approx(0.99, abs=2 * LSB)
        assert np.abs(40.0 * _rerender(root, i) - ears).max() <= 2 * LSB


# ------------------------------------------------------------------ loaders
def test_heard_source_reads_the_side_folder(synth):
    i = _ids(synth)[0]
    src = heard_source(synth, i)
    assert not src.approximate and src.sample_rate == SR and src.fps == 120
    assert src.mono.dtype == np.float32 and src.mono.shape == (int(G.SECONDS * SR),)
    np.testing.assert_array_equal(src.source_world, np.load(synth / "heard" / f"{i}_source.npy"))


def _served_ssl_identity(root, canonicalize, starts=(0, 60), n=2):
    """s_local = R_root(t)^T (s_world(t) - p_root(t)) of the served window == its served SSL;
    returns the windows' world paths."""
    from mospa.data.datamodule import WindowDataset, load_sequence

    cfg = compose([f"data.root={root}", f"data.canonicalize={str(canonicalize).lower()}"])
    paths = {}
    for s in index_dataset(root, GENRE_MAP)["train"][:n]:
        seq = load_sequence(s, np.zeros((300, 4), np.float32), cfg.data, cfg.body)
        mono = heard_source(root, s.id).mono
        for start in starts:
            item = WindowDataset([seq], [(0, start)], 240)[0]
            w = heard_window(root, s.id, start, 240, fps=cfg.data.fps, src_fps=cfg.data.src_fps,
                             canonicalize=canonicalize)
            m = item["motion"].double()
            rot = sixd_to_matrix(m[:, ROOT_ROT])
            local = ((torch.from_numpy(w.source_world).double() - m[:, ROOT_POS])[:, None, :] @ rot)[:, 0]
            np.testing.assert_allclose(local.numpy(), item["ssl"].numpy(), atol=1e-4)
            assert w.sample_rate == SR and w.mono.shape == (240 * 1024,) and w.canonicalized == canonicalize
            np.testing.assert_array_equal(w.mono, mono[start * 1024:(start + 240) * 1024])
            paths[s.id, start] = w.source_world
    return paths


@pytest.mark.parametrize("canonicalize", [False, True])
def test_window_path_gives_the_served_ssl(synth, canonicalize):
    _served_ssl_identity(synth, canonicalize)


def _moved_copy(src, dst, yaw, shift):
    """The whole scene (body and source) rotated by ``yaw`` about Y and shifted by ``shift``:
    the npz root pose, trans and heard/ path move, the local sound_source and the ears do not."""
    from mospa.body.rotations import matrix_to_axis_angle, rotation_about_y

    shutil.copytree(src, dst)
    ry = rotation_about_y(torch.tensor(yaw, dtype=torch.float64)).numpy()
    rest0 = Skeleton.default().rest_joints[0].numpy().astype(np.float64)
    for path in (dst / "motion").glob("*.npz"):
        z = dict(np.load(path))
        poses = z["poses"].astype(np.float64)
        root = axis_angle_to_matrix(torch.from_numpy(poses[:, 0]))
        poses[:, 0] = matrix_to_axis_angle(torch.from_numpy(ry) @ root).numpy()
        trans = (z["trans"].astype(np.float64) + rest0) @ ry.T + shift - rest0
        z.update(poses=poses.astype(np.float32), trans=trans.astype(np.float32))
        np.savez(path, **z)
        hp = dst / "heard" / f"{path.stem}_source.npy"
        np.save(hp, (np.load(hp).astype(np.float64) @ ry.T + shift).astype(np.float32))


def test_window_path_follows_the_canonical_map(synth, tmp_path):
    """On a scene turned by 100 degrees and moved 3 m the served windows still satisfy the
    identity, raw and canonicalized; canonicalized, the path is the original scene's again."""
    moved = tmp_path / "moved"
    _moved_copy(synth, moved, np.radians(100.0), np.array([2.0, 0.0, -1.0]))
    raw_moved = _served_ssl_identity(moved, False, starts=(60,))
    raw = _served_ssl_identity(synth, False, starts=(60,))
    can_moved = _served_ssl_identity(moved, True, starts=(60,))
    can = _served_ssl_identity(synth, True, starts=(60,))
    for k in raw:
        assert np.abs(raw_moved[k] - raw[k]).max() > 1.0  # really another world
        np.testing.assert_allclose(can_moved[k], can[k], atol=1e-4)


def test_window_past_the_end_is_a_clear_error(synth):
    from mospa.data.layout import DatasetError

    with pytest.raises(DatasetError, match="runs past its end"):
        heard_window(synth, _ids(synth)[0], 200, 240)


def test_sam_fallback_is_approximate(tmp_path):
    root = tmp_path / "sam"
    splits = write_fake_sam(root, n_train=2, n_val=1, n_test=1, sr=48000)
    i = splits["train"][0]
    src = heard_source(root, i)
    assert src.approximate and src.label == SAM_LABEL and "mean of the recorded ears" in src.label
    ears = _ears(root, i)
    assert src.sample_rate == 48000
    np.testing.assert_allclose(src.mono, ears.mean(0), atol=2e-7)
    z = np.load(root / "motion" / f"{i}.npz")
    poses = z["poses"].reshape(len(z["trans"]), -1, 3)
    rot = axis_angle_to_matrix(torch.from_numpy(poses[:, :25].astype(np.float64)))
    joints, glob = Skeleton.default().fk_matrices(rot, torch.from_numpy(z["trans"].astype(np.float64)),
                                                  return_global=True)
    back = world_to_local_ssl(src.source_world.astype(np.float64), glob[:, 0].numpy(), joints[:, 0].numpy())
    np.testing.assert_allclose(back, z["sound_source"], atol=1e-4)
    w = heard_window(root, i, 5, 240)  # resampled to the model rate
    assert w.approximate and w.sample_rate == SR and w.mono.shape == (240 * 1024,)
    np.testing.assert_allclose(w.source_world, src.source_world[::4][5:245], atol=1e-6)
    with pytest.raises(Exception, match="no heard/ side folder"):
        heard_source(root, i, fallback=False)


# ------------------------------------------------------------------ the SAM reader ignores heard/
def test_layout_reader_and_check_ignore_heard(synth, tmp_path, capsys):
    from mospa.cli import main

    cfg = compose([f"data.root={synth}"])
    before = fingerprint(index_dataset(synth, GENRE_MAP))
    plain = tmp_path / "plain"
    shutil.copytree(synth, plain, ignore=shutil.ignore_patterns("heard"))
    assert fingerprint(index_dataset(plain, GENRE_MAP)) == before
    # junk in heard/ that would be a problem anywhere the reader looked
    (synth / "heard" / "999990_l.wav").write_bytes(b"not audio")
    (synth / "heard" / "broken.npz").write_bytes(b"")
    try:
        report = check_dataset(synth, cfg.data)
        assert report.ok, report.problems
        assert fingerprint(index_dataset(synth, GENRE_MAP)) == before
        assert sorted(s.id for v in report.sequences.values() for s in v) == sorted(_ids(synth))
        assert main(["data", "check", str(synth)]) == 0
        assert "OK" in capsys.readouterr().out
    finally:
        (synth / "heard" / "999990_l.wav").unlink()
        (synth / "heard" / "broken.npz").unlink()


# ------------------------------------------------------------------ old sets are completed
def test_old_set_without_heard_gets_only_the_side_folder(synth, tmp_path):
    from mospa.data.datamodule import ensure_synthetic

    old = tmp_path / "old"
    shutil.copytree(synth, old)
    shutil.rmtree(old / "heard")
    meta = json.loads((old / "synthetic.json").read_text())
    for k in ("version", "renderer", "heard"):
        meta.pop(k)
    (old / "synthetic.json").write_text(json.dumps(meta))
    stamp = {p: p.stat().st_mtime_ns for p in [*(old / "audio").iterdir(), *(old / "motion").iterdir()]}
    # the set it holds (6 sequences, seed 11): another one would be regenerated, not completed
    cfg = compose([f"data.synth.dir={old}", "data.synth.workers=1", "data.synth.sequences=6", "data.synth.seed=11"])
    assert ensure_synthetic(cfg.data) == old
    assert {p: p.stat().st_mtime_ns for p in stamp} == stamp  # SAM files untouched
    for i in _ids(old):
        np.testing.assert_array_equal(np.load(old / "heard" / f"{i}_source.npy"),
                                      np.load(synth / "heard" / f"{i}_source.npy"))
        np.testing.assert_array_equal(sf.read(str(old / "heard" / f"{i}_mono.wav"))[0],
                                      sf.read(str(synth / "heard" / f"{i}_mono.wav"))[0])
    assert json.loads((old / "synthetic.json").read_text())["version"] == G.SYNTH_VERSION
    mtime = (old / "heard" / "heard.json").stat().st_mtime_ns
    ensure_synthetic(cfg.data)  # complete now: reused as it is
    assert (old / "heard" / "heard.json").stat().st_mtime_ns == mtime


# ------------------------------------------------------------------ renderer choice
def test_unknown_renderer_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match=r"data.synth.renderer='ambisonic': expected one of spherical, kemar"):
        G.generate_dataset(tmp_path / "x", sequences=3, renderer="ambisonic", progress=False)


def test_kemar_without_slab_explains_how_to_install(tmp_path, monkeypatch):
    from mospa.data.datamodule import ensure_synthetic

    monkeypatch.setitem(sys.modules, "slab", None)  # `import slab` raises ImportError
    B._kemar_table.cache_clear()
    try:
        cfg = compose([f"data.synth.dir={tmp_path / 'k'}", "data.synth.renderer=kemar", "data.synth.sequences=3"])
        with pytest.raises(ImportError, match=r"data.synth.renderer=kemar.*pip install 'mospa\[hrtf\]'") as err:
            ensure_synthetic(cfg.data)
        assert "\n" not in str(err.value)
        assert not (tmp_path / "k" / "audio").exists()  # failed before writing anything
    finally:
        B._kemar_table.cache_clear()


@pytest.mark.skipif(not kemar_available(), reason="needs mospa[hrtf] (slab) and PortAudio (libportaudio2)")
def test_kemar_set_differs_and_is_not_reused_for_spherical(synth, tmp_path):
    from mospa.cli import main
    from mospa.data.datamodule import ensure_synthetic

    root = tmp_path / "kemar"
    assert main(["data", "synth", "--out", str(root), "--sequences", "6", "--seed", "11", "--workers", "1",
                 "--renderer", "kemar"]) == 0
    assert json.loads((root / "synthetic.json").read_text())["renderer"] == "kemar"
    for i in _ids(root)[:3]:
        ek, es = _ears(root, i), _ears(synth, i)
        np.testing.assert_array_equal(np.load(root / "motion" / f"{i}.npz")["poses"],
                                      np.load(synth / "motion" / f"{i}.npz")["poses"])
        assert np.abs(ek - es).max() > 0.01  # other ears for the same scene and motion
        assert np.abs(_rerender(root, i, B.render_binaural_hrtf) - ek).max() <= 2 * LSB
    # the same folder asked for with the spherical renderer: regenerated, not reused
    cfg = compose([f"data.synth.dir={root}", "data.synth.sequences=6", "data.synth.seed=11", "data.synth.workers=1"])
    ensure_synthetic(cfg.data)
    assert json.loads((root / "synthetic.json").read_text())["renderer"] == "spherical"
    i = _ids(root)[0]
    np.testing.assert_array_equal(_ears(root, i), _ears(synth, i))


# ------------------------------------------------------------------ the rules redrawn (mospa.evaluation.rules)
def _written_joints(motion_path):
    """FK through the default skeleton of the written npz, (F, 25, 3) at 120 fps."""
    z = np.load(motion_path)
    rot = axis_angle_to_matrix(torch.from_numpy(z["poses"][:, :25].astype(np.float64)))
    return Skeleton.default().fk_matrices(rot, torch.from_numpy(z["trans"].astype(np.float64))).numpy()


def _plan(root):
    meta = json.loads((root / "synthetic.json").read_text())
    specs, _ = G.plan_dataset(meta["sequences"], meta["seed"], meta.get("test_sequences"))
    return meta["seed"], specs


def test_redrawing_the_sets_own_stream_gives_the_written_motion(synth):
    seed, specs = _plan(synth)
    for spec in specs:
        (reaction, joints), = G.redraw_motion(spec, seed, [None])
        np.testing.assert_allclose(joints, _written_joints(synth / "motion" / f"{spec.id}.npz"), atol=1e-4)
        meta = {it["id"]: it for it in json.loads((synth / "synthetic.json").read_text())["items"]}
        assert reaction == meta[spec.id]["reaction"]
    # other streams draw other motion, and a stream is reproducible
    spec = specs[0]
    a, b, a2 = G.redraw_motion(spec, seed, [0, 1, 0])
    assert np.array_equal(a[1], a2[1]) and not np.array_equal(a[1], b[1])


def _window_yaw(joints, frames=240):
    from mospa.evaluation.metrics.reaction import yaw_change_deg

    return float(yaw_change_deg(torch.from_numpy(joints[None, : 4 * frames : 4]))[0])


def _rules_inputs(root):
    seed, specs = _plan(root)
    ids = [s.id for s in specs]
    gt = [_window_yaw(_written_joints(root / "motion" / f"{i}.npz")) for i in ids]
    az = [float(G.SOURCE_POSITIONS[s.location][0]) for s in specs]
    return ids, gt, az


def test_rules_reference_is_the_share_of_draws_the_metrics_count(synth):
    from mospa.evaluation.rules import rules_reference

    ids, gt, az = _rules_inputs(synth)
    r = rules_reference(synth, ids, [0] * len(ids), 240, gt, az, draws=3, progress=False)
    assert r["reproduced_deg"] < 1e-3 and r["clips"] == len(ids) and r["yaw"].shape == (len(ids), 3)
    # the same numbers counted the plain way: every pair of a draw and a mirrored draw
    gt, az = np.array(gt), np.array(az)
    side = np.sign(az)
    y, ym = r["yaw"], r["yaw_mirrored"]
    turning = np.abs(gt) > 20
    tt = [np.mean([abs(v) > 20 and np.sign(v) == side[i] for v in y[i]]) for i in range(len(ids))]
    pairs = [np.mean([abs(u) > 20 and abs(v) > 20 and u * v < 0 for u in y[i] for v in ym[i]]) for i in range(len(ids))]
    assert turning.any()
    assert r["turn_toward"] == pytest.approx(np.mean(np.array(tt)[turning]))
    assert r["swap_mirror"] == pytest.approx(np.mean(np.array(pairs)[turning]))
    assert r["turning_share"] == pytest.approx(np.mean(np.abs(y) > 20))
    aw = [np.mean([abs(v) > 20 and np.sign(v) == -side[i] for v in y[i]]) for i in range(len(ids))]
    st = 1.0 - (np.abs(y) > 20).mean(axis=1)
    mode = [tt[i] > st[i] and tt[i] >= aw[i] for i in range(len(ids))]
    assert r["mode_turn_toward"] == pytest.approx(np.mean(np.array(mode, dtype=float)[turning]))
    modal_turn = [max((y[i] > 20).mean(), (y[i] < -20).mean()) > st[i] for i in range(len(ids))]
    assert r["mode_turning_share"] == pytest.approx(np.mean(modal_turn))


def test_rules_reference_follows_the_table(synth, monkeypatch):
    """A table that always turns: lateral sources turn toward on every draw and the mirrored
    situation the other way; one that never reacts: nothing turns."""
    from mospa.evaluation.rules import rules_reference
    from mospa.synth import choreography

    ids, gt, az = _rules_inputs(synth)
    monkeypatch.setattr(choreography, "choose_reaction", lambda *a, **k: "turn")
    r = rules_reference(synth, ids, [0] * len(ids), 240, gt, az, draws=2, progress=False)
    lateral = (np.abs(az) >= 45) & (np.abs(az) <= 135)
    assert lateral.any()
    side = np.sign(np.array(az))[lateral][:, None]
    assert (np.sign(r["yaw"][lateral]) == side).all() and (np.abs(r["yaw"][lateral]) > 20).all()
    assert (np.sign(r["yaw_mirrored"][lateral]) == -side).all()
    monkeypatch.setattr(choreography, "choose_reaction", lambda *a, **k: "idle")
    r = rules_reference(synth, ids, [0] * len(ids), 240, gt, az, draws=2, progress=False)
    assert r["turn_toward"] == 0.0 and r["turning_share"] == 0.0 and r["swap_mirror"] == 0.0
    assert r["mode_turning_share"] == 0.0


def test_rules_reference_needs_a_synthetic_set(tmp_path, synth):
    from mospa.evaluation.rules import rules_reference

    with pytest.raises(ValueError, match="synthetic.json"):
        rules_reference(tmp_path, ["000000"], [0], 240, [0.0], [0.0], progress=False)
    with pytest.raises(ValueError, match="no clip ids"):
        rules_reference(synth, ["999999"], [0], 240, [0.0], [0.0], progress=False)
