"""Heard through a measured head (issue 24): the KEMAR HRTF and sounds no synthetic class has.

The stand-ins (slab's own generators), where the clips are placed (against a numpy atan2), the
synthetic rules' turn share (against the reaction table's rows), the scoring (against motions
that turn by known angles), the row itself on a tiny untrained checkpoint (rendered by the KEMAR
renderer, never the spherical one) and the learning benchmark's table.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import kemar_available, one_thread  # noqa: F401  (autouse fixture)
from omegaconf import OmegaConf

from mospa.body.rotations import rotation_about_y
from mospa.body.skeleton import Skeleton
from mospa.config import compose
from mospa.evaluation import measured_head as M
from mospa.synth import binaural
from mospa.synth.choreography import REACTION_TABLE

SR = 30720


kemar = pytest.mark.skipif(not kemar_available(), reason="needs the KEMAR HRTF: pip install 'mospa[hrtf]' and "
                           "the PortAudio library (make test installs both)")


@kemar
@pytest.mark.parametrize("name", list(M.SOUNDS))
def test_a_stand_in_is_silent_before_its_onset_at_its_peak_and_new_per_draw(name):
    y = M.stand_in(name, np.random.default_rng(1), 3.0, onset_s=1.0, peak_dbfs=-20.0)
    assert y.dtype == np.float32 and y.shape == (3 * SR,)
    assert not y[:SR].any()
    assert np.abs(y).max() == pytest.approx(0.1, rel=1e-5)
    assert np.sqrt(np.mean(y[SR:SR + SR // 2] ** 2)) > 1e-3  # sounding right after the onset
    again = M.stand_in(name, np.random.default_rng(1), 3.0, onset_s=1.0, peak_dbfs=-20.0)
    other = M.stand_in(name, np.random.default_rng(2), 3.0, onset_s=1.0, peak_dbfs=-20.0)
    assert np.array_equal(y, again) and not np.allclose(y, other)


def test_an_unknown_stand_in_is_refused_by_name():
    with pytest.raises(ValueError, match="stand-in sound 'violin': choose one of speech, phone, blast"):
        M.stand_in("violin", np.random.default_rng(0), 1.0)


@kemar
def test_clips_put_every_sound_at_every_azimuth_and_genre_2m_from_the_initial_head():
    clips = M.measured_head_clips(seed=0, seconds=2.0, sounds=("phone", "blast"), genres=(0, 2))
    assert len(clips.sound) == 2 * 4 * 2 == clips.mono.shape[0] and clips.frames == 60
    assert clips.mono.shape[1] == 2 * SR
    got = sorted(zip(clips.sound, clips.azimuth_deg.tolist(), clips.genre.tolist()))
    want = sorted((s, a, g) for s in ("phone", "blast") for a in (60.0, -60.0, 120.0, -120.0) for g in (0, 2))
    assert got == want
    rel = clips.source_world - np.array([0.0, 1.61, 0.0])
    assert np.allclose(np.linalg.norm(rel, axis=1), 2.0) and np.allclose(rel[:, 1], 0.0)
    assert np.allclose(np.degrees(np.arctan2(rel[:, 0], rel[:, 2])), clips.azimuth_deg)  # + = left (+x)


def turn(prefix: str) -> float:
    """The "turn" weight of the reaction table's row whose situation starts with ``prefix``."""
    rule = next(r for r in REACTION_TABLE if r.situation.startswith(prefix))
    return dict(rule.weights).get("turn", 0.0)


def test_the_data_turn_share_is_the_reaction_tables_turn_weight():
    assert M.data_turn_share("speech", 60, 2.0, -20.0) == turn("anything else")
    assert M.data_turn_share("phone", -120, 2.0, -20.0) == turn("behind and ambiguous")
    assert M.data_turn_share("blast", 60, 2.0, -20.0) == turn("loud_sudden, farther or softer")
    assert M.data_turn_share("blast", -120, 2.0, -20.0) == turn("loud_sudden from behind")
    # 17 dB louder a blast 2 m away is near and loud: the table crouches or flees, no turn
    assert M.data_turn_share("blast", 60, 2.0, -3.0) == turn("loud_sudden, near and loud") == 0.0


def _turning(yaw_end_deg: np.ndarray, frames: int = 30) -> torch.Tensor:
    """(N, frames, 25, 3) rest-pose joints turning about +Y from 0 to yaw_end_deg[i], linearly."""
    rest = Skeleton.default().rest_joints.double()
    out = []
    for end in yaw_end_deg:
        rot = rotation_about_y(torch.linspace(0.0, float(np.radians(end)), frames, dtype=torch.float64))
        out.append(torch.einsum("tij,kj->tki", rot, rest))
    return torch.stack(out)


def _clips_at(azimuths) -> M.MeasuredHeadClips:
    az = np.asarray(azimuths, float)
    src = np.stack([M.source_at(a, 2.0) for a in az])
    return M.MeasuredHeadClips(np.zeros((len(az), 10), np.float32), src, np.zeros(len(az), np.int64),
                               ["speech", "speech", "blast", "blast"], az, 2.0, -20.0, 30)


def test_scoring_counts_turns_toward_the_source_away_from_it_and_too_small():
    clips = _clips_at([60, -60, 120, -120])
    toward = M.score_measured_head(_turning(np.array([40.0, -40.0, 90.0, -90.0])), clips)
    assert toward["turn_toward"] == 1.0 and toward["turn_away"] == 0.0 and toward["clips"] == 4
    assert toward["mean_abs_yaw_deg"] == pytest.approx(65.0, abs=1e-6)
    assert toward["yaw_deg"] == pytest.approx([40.0, -40.0, 90.0, -90.0], abs=1e-6)
    away = M.score_measured_head(_turning(np.array([-40.0, 40.0, 30.0, 90.0])), clips)
    assert away["turn_toward"] == 0.25 and away["turn_away"] == 0.75
    assert away["by_sound"]["speech"]["turn_away"] == 1.0 and away["by_sound"]["blast"]["turn_toward"] == 0.5
    assert away["by_azimuth"]["120"]["clips"] == 2 and away["by_azimuth"]["60"]["turn_toward"] == 0.0
    still = M.score_measured_head(_turning(np.array([10.0, -15.0, 0.0, 19.0])), clips)
    assert still["turn_toward"] == 0.0 and still["turn_away"] == 0.0
    # speech at +-60 degrees, a blast from behind (+-120)
    want = np.mean([turn("anything else")] * 2 + [turn("loud_sudden from behind")] * 2)
    assert toward["data_turn_share"] == pytest.approx(want)
    assert toward["by_sound"]["blast"]["data_turn_share"] == pytest.approx(turn("loud_sudden from behind"))
    clips.azimuth_deg = np.array([60.0, -60.0, 120.0, 120.0])  # the last source sits at -120
    with pytest.raises(ValueError, match="clip 3: its source sits at azimuth -120.0 degrees .* not the 120.0"):
        M.score_measured_head(_turning(np.zeros(4)), clips)


TINY = ["experiment=demo", "model.latent_dim=16", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=32",
        "model.audio_hidden=16", "data.feature_parts=[rms,active]", "data.window=60", "data.stride=60",
        "diffusion.steps=8", "diffusion.sample_steps=2", "sample.hop=60"]


def _tiny_module(path: Path):
    """An untrained tiny checkpoint, loaded as a user's would be."""
    from mospa.data.audio import feature_dims
    from mospa.generation.sample import load_checkpoint
    from mospa.training.module import MotionDiffusionModule

    torch.manual_seed(0)
    cfg = compose(TINY)
    module = MotionDiffusionModule(cfg, audio_dim=feature_dims(list(cfg.data.feature_parts)))
    torch.save({"hyper_parameters": {"cfg": OmegaConf.to_container(cfg, resolve=True), "audio_dim": module.audio_dim},
                "state_dict": module.state_dict()}, path)
    return load_checkpoint(path).eval()


@kemar
def test_the_row_renders_through_kemar_only_and_is_reproducible(monkeypatch, tmp_path):
    calls = {"kemar": 0, "spherical": 0}
    real_kemar, real_sphere = binaural.render_binaural_hrtf, binaural.render_binaural

    def spy(kind, real):
        def f(*a, **kw):
            calls[kind] += 1
            return real(*a, **kw)
        return f

    monkeypatch.setattr(binaural, "render_binaural_hrtf", spy("kemar", real_kemar))
    monkeypatch.setattr(binaural, "render_binaural", spy("spherical", real_sphere))
    module = _tiny_module(tmp_path / "tiny.ckpt")
    clips = M.measured_head_clips(seed=0, seconds=2.0, sounds=("blast",), azimuths=(60.0, -120.0), genres=(1,))
    a = M.measured_head_row(module, clips, steps=2, seed=3)
    assert calls["kemar"] >= 2 and calls["spherical"] == 0
    assert a["clips"] == 2 and 0.0 <= a["turn_toward"] <= 1.0 and np.isfinite(a["yaw_deg"]).all()
    assert a["label"] == M.LABEL and "not recordings" in a["label"]
    b = M.measured_head_row(module, clips, steps=2, seed=3)
    assert a["yaw_deg"] == b["yaw_deg"]


def test_the_learning_benchmark_prints_the_measured_head_rows_apart(capsys):
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"
    spec = importlib.util.spec_from_file_location("learning_benchmark", path)
    lb = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lb)

    def row(ts, tt):
        part = {"clips": 36, "turn_toward": tt, "turn_away": 0.1, "mean_abs_yaw_deg": 30.0, "data_turn_share": 0.5}
        return {"model": "mospa", "ssl": "kemar", "input": M.LABEL, "hands": lb.KEMAR_HANDS, "sample_steps": 4,
                "train_seed": ts, "run_dir": f"r{ts}", **part, "yaw_deg": [float(ts)] * 36,
                "by_sound": {"speech": {**part, "clips": 12}}, "by_azimuth": {"60": {**part, "clips": 18}}}

    grouped = lb.aggregate([row(0, 0.2), row(1, 0.4), {**row(0, 0.9), "ssl": "heard", "input": "heard"}])
    assert [g["ssl"] for g in grouped] == ["kemar", "heard"] and "yaw_deg" not in grouped[0]
    assert grouped[0]["turn_toward"]["mean"] == pytest.approx(0.3)
    args = type("A", (), {"seed": 1, "sequences": 10, "minutes": None, "steps": 5, "kemar": True})()
    lb.print_table(grouped, args, {})
    text = capsys.readouterr().out
    table, kemar_table = text.split("Heard through a measured head")
    assert "| mospa | heard |" in table and "| mospa | kemar |" not in table
    assert "| mospa all | 4 | 2 | 36 | 0.30 ± " in kemar_table and "| mospa speech | 4 | 2 | 12 |" in kemar_table
    assert "| mospa +-60 deg | 4 | 2 | 18 |" in kemar_table and "there is no ground truth" in kemar_table
