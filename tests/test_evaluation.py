"""mospa eval / mospa run: the table, its rows, CIs over repeats, and refusing a wrong evaluator."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from fakesam import write_fake_sam

from mospa.body.joints import FOOT_JOINTS, JOINT_NAMES, NUM_JOINTS
from mospa.body.rotations import axis_angle_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.cli import main
from mospa.config import compose
from mospa.data.motion import vector_from_rotations
from mospa.evaluation.metrics.stats import mean_ci
from mospa.evaluation.protocol import EvaluationError, MetricSuite, evaluate

TINY = [
    "experiment=demo", "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64",
    "model.audio_hidden=32", "data.batch_size=2", "data.feature_parts=[mfcc,rms,active]", "data.extract_workers=1",
    "trainer.max_epochs=1", "trainer.enable_progress_bar=false", "logger.wandb.enabled=false",
    "evaluator.max_epochs=2", "evaluator.batch_size=4", "evaluator.recon_epochs=1", "eval.repeats=3",
    "eval.batch_size=8", "diffusion.sample_steps=2", "train.sample_clips=0",
]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=6, n_val=2, n_test=6, seconds=8.5, sr=16000)
    out = tmp_path_factory.mktemp("run")
    assert main(["run", *TINY, f"data.root={root}", f"run.dir={out}"]) == 0
    return root, out


@pytest.mark.slow
def test_run_writes_the_table(run):
    root, out = run
    res = json.loads((out / "eval.json").read_text())
    methods = [r["method"] for r in res["rows"]]
    assert methods == ["Real motion", "Random training motion", "Mean pose", "model"]
    assert res["repeats"] == 3 and res["clips"] == 6 and "mospa" in res["protocol"]
    model = res["rows"][-1]["metrics"]
    assert res["scoring"].startswith("fk") and res["checkpoint"]["path"].endswith(".ckpt")
    assert res["floor"]["source"].startswith("estimated")
    for key in ("FID", "FID_pooled", "R@1", "R@3", "Diversity", "APD", "MPJPE", "PA_MPJPE", "M_MPJPE", "foot_skating",
                "PFC", "penetration_mm", "facing_error_deg", "approach_accuracy", "swap_yaw_error_deg"):
        assert key in model, key
    # the CI is the t-interval over the per-repeat FIDs
    per = model["FID_per_repeat"]["values"]
    m, ci = mean_ci(per, method="t")
    assert model["FID"]["mean"] == pytest.approx(m) and model["FID"]["ci"] == pytest.approx(ci)
    real = res["rows"][0]["metrics"]
    assert real["MPJPE"]["mean"] == pytest.approx(0.0, abs=1e-9)
    assert res["rows"][2]["metrics"]["APD"]["mean"] == pytest.approx(0.0, abs=1e-4)  # mean pose does not move
    assert 0.0 <= model["R@1"]["mean"] <= model["R@3"]["mean"] <= 1.0
    md = (out / "eval.md").read_text()
    assert "| model |" in md and "95% t-interval" in md
    assert (out / "eval.csv").read_text().count("\n") > 20


@pytest.mark.slow
def test_eval_uses_the_evaluators_features_and_refuses_other_data(run, tmp_path, capsys):
    root, out = run
    ev = next((root / "cache" / "evaluators").glob("*/evaluator.ckpt"))
    ckpt = out / "checkpoints" / "last.ckpt"
    # same data, same evaluator: fine, and --repeats overrides
    assert main(["eval", "--ckpt", str(ckpt), "--evaluator", str(ev), "--repeats", "2", "--out", str(tmp_path / "e"),
                 "eval.swap_test=false", "eval.reference_rows=false"]) == 0
    res = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert res["repeats"] == 2 and [r["method"] for r in res["rows"]] == ["model"]
    # an evaluator trained on other feature parts scores the model on its own features
    assert main(["train-evaluator", *TINY, f"data.root={root}", "data.feature_parts=[mfcc]",
                 f"run.dir={tmp_path / 'ev2'}"]) == 0
    assert main(["eval", "--ckpt", str(ckpt), "--evaluator", str(tmp_path / "ev2" / "evaluator.ckpt"), "--repeats", "2",
                 "--out", str(tmp_path / "e2"), "eval.swap_test=false", "eval.reference_rows=false"]) == 0
    # an evaluator of another dataset is refused, naming what differs and the fix
    other = tmp_path / "other"
    write_fake_sam(other, n_train=4, n_val=1, n_test=2, seconds=8.5, sr=16000, seed=5)
    assert main(["train-evaluator", *TINY, f"data.root={other}", f"run.dir={tmp_path / 'ev3'}"]) == 0
    capsys.readouterr()
    rc = main(["eval", "--ckpt", str(ckpt), "--evaluator", str(tmp_path / "ev3" / "evaluator.ckpt"),
               "--out", str(tmp_path / "e3")])
    assert rc != 0
    err = capsys.readouterr().err
    assert "fingerprint" in err.lower() and "mospa train-evaluator" in err
    assert not (tmp_path / "e3" / "eval.json").exists()


@pytest.mark.slow
def test_training_logs_val_fid_with_an_evaluator(run, tmp_path):
    import csv

    root, _ = run
    ev = next((root / "cache" / "evaluators").glob("*/evaluator.ckpt"))
    out = tmp_path / "t"
    over = [t for t in TINY if not t.startswith("train.sample_clips")]
    assert main(["train", *over, f"data.root={root}", f"run.dir={out}", f"train.evaluator={ev}",
                 "train.sample_clips=2", "train.sample_every_n_epochs=1"]) == 0
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    fid = [float(r["val/FID"]) for r in rows if r.get("val/FID")]
    r1 = [float(r["val/R@1"]) for r in rows if r.get("val/R@1")]
    assert len(fid) == 1 and np.isfinite(fid[0]) and fid[0] >= 0
    assert len(r1) == 1 and 0 <= r1[0] <= 1


# ---------------------------------------------------------------- fast: the scoring path, on stubs
T_CLIP, N_TEST = 24, 5


def _sequences(n, seed):
    """n valid 300-d sequences of 2 * T_CLIP frames (positions = FK of the rotations)."""
    g = torch.Generator().manual_seed(seed)
    t = 2 * T_CLIP
    aa = torch.cumsum(0.05 * torch.randn(n, t, NUM_JOINTS, 3, generator=g), dim=1)
    trans = torch.cumsum(0.01 * torch.randn(n, t, 3, generator=g), dim=1)
    return vector_from_rotations(axis_angle_to_matrix(aa), trans, Skeleton.default()).float()


class StubData:
    """What evaluate reads of a data module: test/train windows (the first T_CLIP frames of
    longer sequences, so their last velocity is not zero, as SAM's windows), train sequences."""

    def __init__(self, root, data_cfg):
        self.root, self.data_cfg, self.stats = root, data_cfg, None
        test, train = _sequences(N_TEST, 0), _sequences(4, 1)
        item = lambda m, i: {"audio": torch.zeros(T_CLIP, 2), "ssl": torch.ones(T_CLIP, 3),  # noqa: E731
                             "genre": torch.tensor(i % 3), "motion": m[:T_CLIP], "id": f"{i:03d}0"}
        self.datasets = {"test": [item(m, i) for i, m in enumerate(test)],
                         "train": [item(m, i) for i, m in enumerate(train)]}
        self.splits = {"train": [type("S", (), {"motion": m.numpy()}) for m in train]}


class Disagreeing:
    """A 'model' whose samples rotate exactly as the ground truth while its position and
    velocity channels say something else (joints 1..24 moved 0.2 m, velocities noise)."""

    skeleton = Skeleton.default()

    def generate(self, batch, generator=None, **_):
        m = batch["motion"].clone()
        m[..., 3:75] += 0.2
        m[..., 225:300] = torch.randn(m[..., 225:300].shape, generator=generator)
        return m


class SpyEvaluator:
    """Embeds a motion by its time-mean; remembers every motion it was given."""

    protocol, path, meta, embedding_dim = "mospa", "spy", {}, 300

    def __init__(self):
        self.seen = []

    def encode_motion(self, motion):
        self.seen.append(motion.clone())
        return motion.mean(dim=1)

    def encode_audio(self, audio, ssl, genre):
        return torch.randn(audio.shape[0], 300, generator=torch.Generator().manual_seed(3))


def _stub_eval(tmp_path, *over, evaluator=None, checkpoint=None, model=None):
    root = tmp_path / "data"
    (root / "splits").mkdir(parents=True)
    for split, ids in (("train", ["0000", "0010"]), ("val", ["0020"]), ("test", ["0030", "0040", "0050"])):
        (root / "splits" / f"crossmodal_{split}.txt").write_text("\n".join(ids) + "\n")
    (root / "ignore_list.txt").write_text("0040\n0050\n9990\n")
    cfg = compose(["eval.repeats=2", "eval.swap_test=false", f"eval.batch_size={N_TEST}", *over])
    dm = StubData(root, cfg.data)
    return evaluate(model or Disagreeing(), dm, evaluator, cfg, tmp_path / "out", progress=False, checkpoint=checkpoint)


def _model(res):
    return next(r["metrics"] for r in res["rows"] if r["method"] == "model")


def test_a_prediction_is_scored_by_its_rotations_not_its_position_channels(tmp_path):
    spy = SpyEvaluator()
    # reference rows with the model's seeds (2 repeats): Diversity's pairs are drawn per seed
    res = _stub_eval(tmp_path / "fk", "eval.reference_repeats=2", evaluator=spy)
    model, real = _model(res), res["rows"][0]["metrics"]
    # the rotations are the ground truth's: every joint-position metric says so
    for k in ("MPJPE", "MPJPE_root", "PA_MPJPE", "M_MPJPE"):
        assert model[k]["mean"] == pytest.approx(0.0, abs=1e-3), k
    assert res["scoring"].startswith("fk")
    for k in ("APD", "foot_skating", "PFC", "penetration_mm", "floating_mm", "Diversity"):
        assert model[k]["mean"] == pytest.approx(real[k]["mean"], rel=1e-5, abs=1e-6), k
    assert model["FID"]["mean"] == pytest.approx(0.0, abs=1e-6)
    # the evaluator saw FK vectors: the ground truth's own joints, velocities per frame with the
    # window's last one zero, for the ground truth as for the samples
    real_in, model_in = spy.seen[0], spy.seen[1]
    torch.testing.assert_close(model_in, real_in, atol=1e-5, rtol=0)
    gt = torch.stack([it["motion"] for it in StubData(tmp_path, None).datasets["test"]])
    torch.testing.assert_close(model_in[..., :225], gt[..., :225], atol=1e-5, rtol=0)
    joints = model_in[..., :75].reshape(N_TEST, T_CLIP, NUM_JOINTS, 3)
    torch.testing.assert_close(model_in[:, :-1, 225:], (joints[:, 1:] - joints[:, :-1]).reshape(N_TEST, -1, 75))
    assert torch.equal(model_in[:, -1, 225:], torch.zeros(N_TEST, 75))
    # raw scoring judges the position channels: 0.2 m off on every axis of 24 joints
    raw = _stub_eval(tmp_path / "raw", "eval.scoring=raw")
    assert raw["scoring"].startswith("raw")
    assert _model(raw)["MPJPE"]["mean"] == pytest.approx(1000 * 0.2 * np.sqrt(3) * 24 / 25, rel=1e-3)
    for name in ("eval.md", "eval.csv"):
        assert "raw (" in (tmp_path / "raw" / "out" / name).read_text()
    assert "Scoring: fk (" in (tmp_path / "fk" / "out" / "eval.md").read_text()


class Greedy(Disagreeing):
    """Disagreeing, drawing ten times as much from the sampling generator (another sampler)."""

    def generate(self, batch, generator=None, **kw):
        torch.randn(10 * batch["motion"].numel(), generator=generator)
        return super().generate(batch, generator=generator, **kw)


class MirroringData(StubData):
    """StubData whose training windows are a WindowDataset that serves them mirrored at
    random (data.mirror_augment), drawing from torch's global generator."""

    def __init__(self, root, data_cfg):
        super().__init__(root, data_cfg)
        from mospa.data.datamodule import Sequence, WindowDataset

        seqs = [Sequence(id=f"{i:03d}0", genre=i % 3, audio=np.zeros((2 * T_CLIP, 2), np.float32),
                         ssl=np.ones((2 * T_CLIP, 3), np.float32), motion=m.motion)
                for i, m in enumerate(self.splits["train"])]
        self.datasets["train"] = WindowDataset(seqs, [(i, 0) for i in range(len(seqs))], T_CLIP, mirror=0.5)


@pytest.mark.slow
def test_reference_rows_do_not_depend_on_the_model_scored(tmp_path, monkeypatch):
    """Real motion (its bootstrap), Random training motion (its picks, never mirrored by the
    training augmentation) and Mean pose come out the same for two models whose samplers draw
    differently from the repeat's generator, whatever torch's global generator holds."""
    monkeypatch.setattr(f"{__name__}.StubData", MirroringData)
    torch.manual_seed(1)
    a = _stub_eval(tmp_path / "a", "eval.repeats=3", evaluator=SpyEvaluator())
    torch.manual_seed(2)
    b = _stub_eval(tmp_path / "b", "eval.repeats=3", evaluator=SpyEvaluator(), model=Greedy())
    for row_a, row_b in zip(a["rows"][:3], b["rows"][:3]):
        assert row_a["method"] == row_b["method"]
        for k in ("FID", "Diversity", "APD", "R@1"):
            assert row_a["metrics"][k] == row_b["metrics"][k], (row_a["method"], k)
        assert row_a["metrics"]["FID"]["n"] == 30  # 3 repeats; the reference rows at least 30
    assert _model(a)["FID"]["n"] == 3 and a["reference_repeats"] == 30
    assert "3 repeats (reference rows 30)" in (tmp_path / "a" / "out" / "eval.md").read_text()
    c = _stub_eval(tmp_path / "c", "eval.repeats=3", "eval.reference_repeats=4", evaluator=SpyEvaluator())
    assert c["rows"][1]["metrics"]["FID"]["n"] == 4
    with pytest.raises(EvaluationError, match="reference_repeats"):
        _stub_eval(tmp_path / "d", "eval.reference_repeats=1")


def _spy_suites(monkeypatch) -> list:
    """Every MetricSuite evaluate builds, appended to the returned list as it is made."""
    made = []
    init = MetricSuite.__init__

    def spy_init(self, *a, **k):
        init(self, *a, **k)
        made.append(self)

    monkeypatch.setattr(MetricSuite, "__init__", spy_init)
    return made


def test_reference_rows_equal_the_whole_suite_run_per_draw(tmp_path, monkeypatch):
    """The Real motion row computes what does not draw with the seed once: every one of its
    metrics but the bootstrap FID is the mean over draws of the whole suite run per draw."""
    made = _spy_suites(monkeypatch)
    res = _stub_eval(tmp_path, "eval.repeats=2", "eval.reference_repeats=3", evaluator=SpyEvaluator())
    suite = made[0]
    real = res["rows"][0]
    assert real["method"] == "Real motion"
    seed0 = int(compose([]).eval.seed)
    per_draw = [suite(suite.test["motion"], seed0 + r, suite.real_emb) for r in range(3)]
    assert {"R@1", "Diversity", "APD", "MPJPE", "foot_skating"} <= set(per_draw[0])
    for k in per_draw[0]:
        if k == "FID":  # the row's FID is a bootstrap resample's, not the suite's
            continue
        if not np.isfinite(per_draw[0][k]):  # (no turning clip here: turn rates are NaN, left out)
            assert k not in real["metrics"], k
            continue
        want = float(np.mean([d[k] for d in per_draw]))
        assert real["metrics"][k]["mean"] == pytest.approx(want, rel=1e-12, abs=1e-12), k
        assert real["metrics"][k]["n"] == 3, k
    # the seeded metrics do draw: Diversity differs between draws of the same motion
    assert len({d["Diversity"] for d in per_draw}) > 1


class ValData(StubData):
    """StubData with a validation split: windows of other sequences than the test clips."""

    def __init__(self, root, data_cfg):
        super().__init__(root, data_cfg)
        self.datasets["val"] = [dict(it, motion=m[:T_CLIP], id=f"{i:03d}9") for i, (it, m) in
                                enumerate(zip(self.datasets["train"], _sequences(3, 7)))]


def test_held_out_real_row_draws_the_val_split_and_leaves_the_other_rows_alone(tmp_path, monkeypatch):
    """eval.held_out_real adds "Real motion (val split)": per draw, for each test clip a random
    val window (recomputed here from the draw's seed with the suite itself); the other rows keep
    their numbers; without a val split it is refused by name."""
    from mospa.evaluation.metrics.scoring import scored_motion
    from mospa.evaluation.protocol import HELD_OUT_REAL

    made = _spy_suites(monkeypatch)
    monkeypatch.setattr(f"{__name__}.StubData", ValData)
    over = ("eval.repeats=2", "eval.reference_repeats=3")
    plain = _stub_eval(tmp_path / "a", *over, evaluator=SpyEvaluator())
    held = _stub_eval(tmp_path / "b", *over, "eval.held_out_real=true", evaluator=SpyEvaluator())
    assert [r["method"] for r in held["rows"]] == ["Real motion", HELD_OUT_REAL, "Random training motion", "Mean pose",
                                                  "model"]
    assert HELD_OUT_REAL not in [r["method"] for r in plain["rows"]]
    others = [r for r in held["rows"] if r["method"] != HELD_OUT_REAL]
    for a, b in zip(plain["rows"], others):
        assert a["method"] == b["method"] and a["metrics"]["FID"] == b["metrics"]["FID"], a["method"]
    suite, dm = made[-1], ValData(None, compose([]).data)
    seed0, n, val = int(compose([]).eval.seed), len(suite.test["motion"]), dm.datasets["val"]
    cfg = compose(["eval.repeats=2"])
    per_draw = []
    for r in range(3):
        g = torch.Generator().manual_seed(seed0 + r)
        torch.randint(0, n, (n,), generator=g)                      # the Real row's bootstrap
        torch.randint(0, len(dm.datasets["train"]), (n,), generator=g)  # the Random row's picks
        pick = torch.randint(0, len(val), (n,), generator=g).tolist()
        motion = scored_motion(torch.stack([val[i]["motion"] for i in pick]), Skeleton.default(), cfg.eval.scoring)
        per_draw.append(suite(motion, seed0 + r))
    row = next(r["metrics"] for r in held["rows"] if r["method"] == HELD_OUT_REAL)
    for k in ("FID", "MPJPE", "Diversity"):
        assert row[k]["mean"] == pytest.approx(float(np.mean([d[k] for d in per_draw])), rel=1e-9), k
        assert row[k]["n"] == 3
    monkeypatch.undo()  # the plain StubData again: no val split
    with pytest.raises(EvaluationError, match="eval.held_out_real=true needs the validation split"):
        _stub_eval(tmp_path / "c", "eval.held_out_real=true")


def test_the_table_names_protocol_scoring_checkpoint_and_the_ignore_list(tmp_path):
    res = _stub_eval(tmp_path / "a", "experiment=paper", checkpoint={"path": "/x/last.ckpt", "reason": "last epoch"})
    assert "ignore list ignore_list.txt applied: 2 listed sequence(s) left out" in res["protocol"]
    assert res["checkpoint"] == {"path": "/x/last.ckpt", "reason": "last epoch"}
    md = (tmp_path / "a" / "out" / "eval.md").read_text()
    assert "Checkpoint: /x/last.ckpt (last epoch)." in md and "Scoring: fk" in md and "ignore list" in md
    csv_text = (tmp_path / "a" / "out" / "eval.csv").read_text()
    assert csv_text.splitlines()[0] == "method,metric,mean,ci,protocol,scoring,checkpoint"
    assert "/x/last.ckpt (last epoch)" in csv_text
    res = _stub_eval(tmp_path / "b", "experiment=paper", "data.ignore_list=null", checkpoint="/y/best.ckpt")
    assert "ignore list not applied" in res["protocol"] and res["checkpoint"]["path"] == "/y/best.ckpt"


LF, RF, LA = JOINT_NAMES.index("left_foot"), JOINT_NAMES.index("right_foot"), JOINT_NAMES.index("left_ankle")


def _standing(n, t, floor):
    j = Skeleton.default().rest_joints.numpy()
    clip = np.repeat(np.repeat(j[None, None], t, 1), n, 0)
    clip[..., 1] += floor - clip[..., list(FOOT_JOINTS), 1].min() + 0.01  # lowest foot joint 1 cm up
    return clip


def _vectors(joints):
    v = np.zeros((*joints.shape[:2], 300))
    v[..., :75] = joints.reshape(*joints.shape[:2], 75)
    return torch.from_numpy(v)


def numpy_skating(joints, floor, feet, two_part, fps=30.0, height=0.05, speed=0.5):
    """(clips, frame pairs, feet) skating mask: contact below `height` above the floor at t and
    t + 1, horizontal speed above `speed`, and (GMD's two-part test) its 5-frame average too."""
    import scipy.ndimage

    f = joints[:, :, feet]
    v = np.linalg.norm(f[:, 1:][..., [0, 2]] - f[:, :-1][..., [0, 2]], axis=-1) * fps
    avg = scipy.ndimage.uniform_filter1d(v, size=5, axis=1, mode="constant", origin=0)
    h = f[..., 1] - floor
    skate = (h[:, :-1] < height) & (h[:, 1:] < height) & (v > speed)
    return skate & (avg > speed) if two_part else skate


def numpy_gmd(joints, floor):
    return numpy_skating(joints, floor, [LF, RF], True).any(-1).mean()


def test_suite_reports_gmd_skating_m_mpjpe_and_measures_heights_from_the_data_floor():
    n, t, floor = 3, 30, 0.4  # a capture whose ground is 0.4 m above y = 0
    gt = _standing(n, t, floor)
    gt[:, :, list(FOOT_JOINTS), 1] += np.abs(0.02 * np.random.default_rng(0).normal(size=(n, t, 4)))
    want_floor = np.percentile(gt[:, :, list(FOOT_JOINTS), 1].min(-1), 5.0)
    test = {"motion": _vectors(gt)}
    src = torch.ones(n, t, 3, dtype=torch.float64)
    suite = MetricSuite(compose([]), None, test, src, None, None)
    assert suite.floor == pytest.approx(want_floor) and "percentile" in suite.floor_source
    pred = gt.copy()
    pred[:, :, LF, 0] += 1.0 / 30 * np.arange(t)  # the left foot slides at 1 m/s on that ground
    pred[:, :, LA, 2] += 1.0 / 30 * np.arange(t)  # so does the left ankle (not one of GMD's joints)
    out = suite(_vectors(pred), seed=0)
    assert out["foot_skating"] == pytest.approx(numpy_gmd(pred, want_floor)) and out["foot_skating"] > 0.8
    # an ankle sliding on the ground: skating for the instantaneous 4-joint ratio, not for GMD's
    ankle_only = gt.copy()
    ankle_only[:, :, LA, 2] += 1.0 / 30 * np.arange(t)
    ankle_only[:, :, LA, 1] = ankle_only[:, :, LF, 1]
    out = suite(_vectors(ankle_only), seed=0)
    inst = numpy_skating(ankle_only, want_floor, list(FOOT_JOINTS), False).mean()
    assert out["foot_skating"] == 0.0 and out["foot_skating_inst"] == pytest.approx(inst) and inst > 0.2
    # the same slide judged against y = 0 (eval.floor=0) is a foot in the air
    flat = MetricSuite(compose(["eval.floor=0.0"]), None, test, src, None, None)
    assert flat.floor == 0.0 and flat(_vectors(pred), seed=0)["foot_skating"] == 0.0
    # penetration and floating from the floor: the whole body 3 cm under the estimated ground
    sunk = gt.copy()
    sunk[..., 1] -= 0.03 + (gt[..., 1].min(-1, keepdims=True) - want_floor)
    pen = np.maximum(0.0, -(sunk[..., 1].min(-1) - want_floor + 0.005)).mean() * 1000
    got = suite(_vectors(sunk), seed=0)
    assert got["penetration_mm"] == pytest.approx(pen) and got["penetration_mm"] == pytest.approx(25.0)
    assert got["floating_mm"] == 0.0
    # M-MPJPE as the release: each frame centred on its joint mean
    g = np.random.default_rng(1)
    noisy = gt + 0.05 * g.normal(size=gt.shape) + g.normal(size=(n, t, 1, 3))
    centred = lambda x: x - x.mean(-2, keepdims=True)  # noqa: E731
    want = 1000 * np.linalg.norm(centred(noisy) - centred(gt), axis=-1).mean()
    assert suite(_vectors(noisy), seed=0)["M_MPJPE"] == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("scoring", ["fk", "raw"])
def test_training_validation_scores_samples_like_mospa_eval(scoring):
    import types

    from mospa.training.module import MotionDiffusionModule

    cfg = compose(["experiment=demo", "model.latent_dim=16", "model.num_layers=1", "model.num_heads=2",
                   "model.ff_dim=32", "model.audio_hidden=16", "data.normalize_motion=false", "train.sample_clips=3",
                   f"data.window={T_CLIP}", f"eval.scoring={scoring}"])
    module = MotionDiffusionModule(cfg, audio_dim=2)
    module.trainer = types.SimpleNamespace(max_epochs=1, current_epoch=0, world_size=1)
    logged = {}
    module.log = lambda name, value, **kw: logged.__setitem__(name, float(value))
    module.generate = lambda batch, generator=None, **kw: Disagreeing().generate(batch, generator)
    batch = {k: (torch.stack([it[k] for it in StubData(None, None).datasets["test"]]) if k != "id" else None)
             for k in ("audio", "ssl", "genre", "motion")}
    module.validation_step(batch, 0)
    want = 0.0 if scoring == "fk" else 1000 * 0.2 * np.sqrt(3) * 24 / 25
    assert logged["val/recon_mpjpe_mm"] == pytest.approx(want, abs=1e-2)


def test_eval_ssl_world_closes_the_loop_and_the_table_names_the_mode(tmp_path):
    """eval.ssl=world: the model is never given the ground-truth local track; every pass is fed
    the world source seen from the motion it generated itself. eval.ssl=gt feeds the track."""
    from mospa.training.registry import build_module

    def spied(*over):
        cfg = compose(["experiment=demo", "model.latent_dim=16", "model.num_layers=1", "model.num_heads=2",
                       "model.ff_dim=32", "model.audio_hidden=16", f"data.window={T_CLIP}", "data.feature_parts=[rms]", "eval.repeats=2",
                       f"eval.batch_size={N_TEST}", "eval.steps=2", "sample.hop=8", *over])
        module = build_module(cfg, audio_dim=2).eval()
        fed, real_generate = [], module.generate

        def generate(cond, **kw):
            fed.append(cond["ssl"].clone())
            return real_generate(cond, **kw)

        module.generate = generate
        root = tmp_path / "data" / "splits"
        root.mkdir(parents=True, exist_ok=True)
        dm = StubData(tmp_path / "data", cfg.data)
        res = evaluate(module, dm, None, cfg, tmp_path / cfg.eval.ssl, progress=False)
        return res, fed

    ones, mirrored = torch.ones(N_TEST, T_CLIP, 3), torch.tensor([-1.0, 1.0, 1.0]).expand(N_TEST, T_CLIP, 3)
    res, fed = spied("eval.ssl=gt")
    # repeat 0, its swap test, the genre swap's dull and sensitive passes, repeat 1
    assert res["ssl"].startswith("gt") and len(fed) == 5
    assert torch.equal(fed[1], mirrored) and all(torch.equal(fed[i], ones) for i in (0, 2, 3, 4))
    res, fed = spied("eval.ssl=world")
    assert res["ssl"].startswith("world (the ground truth's source placed in the world, ") and "hops of 8 frames" in res["ssl"]
    assert not any(torch.equal(f, ones) or torch.equal(f, mirrored) for f in fed)
    # a preliminary pass and one pass a hop (24 frames, hops of 8), for each of 2 repeats, the swap
    # test and the genre swap's 2
    assert len(fed) == 5 * (1 + 3)
    model = _model(res)
    for key in ("facing_error_deg", "facing_error_last_deg", "approach_accuracy", "swap_mirror"):
        assert key in model, key
    assert "SSL: world (" in (tmp_path / "world" / "eval.md").read_text()
    with pytest.raises(EvaluationError, match="eval.ssl='local'"):
        spied("eval.ssl=local")


def test_the_cached_evaluator_is_keyed_by_the_feature_recipe():
    from mospa.evaluation.protocol import evaluator_cache_key

    base = evaluator_cache_key(compose([]))
    assert evaluator_cache_key(compose(["data.features.causal=false"])) == base
    assert evaluator_cache_key(compose(["data.features.causal=true"])) != base
    assert evaluator_cache_key(compose(["data.feature_parts=[mfcc]"])) != base
    assert evaluator_cache_key(compose(["evaluator.max_epochs=3"])) != base


class GenreWalker(Disagreeing):
    """Stands still at the clip's first frame and walks along x at 0.3 m/s per genre index: its
    genre alone sets its speed."""

    def generate(self, batch, generator=None, **kw):
        m = batch["motion"][:, :1].repeat(1, batch["motion"].shape[1], 1).clone()
        t = torch.arange(m.shape[1], dtype=m.dtype)
        m[..., 0] += batch["genre"].to(m.dtype)[:, None] * 0.01 * t
        return m


def test_the_genre_swap_scores_each_clip_as_dull_and_as_sensitive(tmp_path):
    walker = _model(_stub_eval(tmp_path / "w", model=GenreWalker()))
    # sensitive (genre 2) walks 0.6 m/s, dull (genre 0) stands: every joint, every clip
    assert walker["genre_swap_gap"]["mean"] == pytest.approx(0.6, rel=1e-4)
    assert walker["genre_swap_faster"]["mean"] == 1.0
    deaf = _model(_stub_eval(tmp_path / "d"))  # Disagreeing ignores its genre
    assert deaf["genre_swap_gap"]["mean"] == 0.0 and deaf["genre_swap_faster"]["mean"] == 0.0
    off = _model(_stub_eval(tmp_path / "o", "eval.genre_swap_test=false", model=GenreWalker()))
    assert "genre_swap_gap" not in off
