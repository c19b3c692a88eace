"""mospa eval / mospa run: the table, its rows, CIs over repeats, and refusing a wrong evaluator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fakesam import write_fake_sam
from mospa.cli import main
from mospa.metrics.stats import mean_ci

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
    for key in ("FID", "FID_pooled", "R@1", "R@3", "Diversity", "APD", "MPJPE", "PA_MPJPE", "foot_skating",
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
