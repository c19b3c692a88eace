"""Seeds as replicates: the replicate axis and --replicates, the report grouped over seeds (t-intervals,
Welch's test against a reference row, Holm's correction), resuming a replicated sweep, and wandb's
grouped view. All fast: fake run folders and a stand-in program, no training."""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from helpers import wandb_records
from mospa.config import compose
from mospa.runs import build_loggers, finish_wandb
from mospa.sweeps import (
    SweepError,
    expand,
    load,
    parse,
    sweep_report_command,
    sweep_run_command,
)
from mospa.sweeps.runner import SweepRunner, run_args, write_manifest
from mospa.sweeps.spec import with_replicates
from mospa.sweeps.summary import holm, welch

REPO = Path(__file__).resolve().parents[1]
SWEEPS = REPO / "sweeps"


# ------------------------------------------------------------------ fake sweep folders
def fake_folder(root: Path, rows: dict[str, list[float | None]], name: str = "abl", eval_ci: float = 0.01) -> Path:
    """A replicated sweep folder as `mospa sweep run` leaves it: sweep.json, and per (row, seed) a
    status.json and an eval.json whose model FID is the given value (None: the run is missing)."""
    seeds = max(len(v) for v in rows.values())
    sweep = parse({"name": name, "method": "grid", "command": ["mospa", "run", "${args_no_hyphens}"],
                   "parameters": {"experiment": {"value": "demo"}, "ablation": {"values": list(rows)},
                                  "run.seed": {"values": list(range(seeds))}}})
    runs = expand(sweep)
    d = root / name
    d.mkdir(parents=True)
    write_manifest(sweep, runs, d, 0)
    for r in runs:
        vals = rows[r.row]
        v = vals[r.replicate] if r.replicate < len(vals) else None
        if v is None:
            continue
        (d / r.id).mkdir()
        (d / r.id / "status.json").write_text(json.dumps({"state": "done", "params": r.params, "row": r.row,
                                                          "name": r.name, "replicate": r.replicate}))
        (d / r.id / "eval.json").write_text(json.dumps({"protocol": "fake", "rows": [
            {"method": "model", "metrics": {"FID": {"mean": v, "ci": eval_ci, "n": 3},
                                            "R@1": {"mean": 0.5, "ci": 0.0, "n": 3}}}]}))
    return d


def csv_rows(d: Path) -> tuple[dict[str, dict], list[dict]]:
    with open(d / "report.csv") as fh:
        lines = list(csv.DictReader(fh))
    return {r["row"]: r for r in lines if r["level"] == "row"}, [r for r in lines if r["level"] == "seed"]


# ------------------------------------------------------------------ grouping over seeds
def test_rows_are_grouped_over_seeds_with_a_t_interval(tmp_path):
    full, other = [2.00, 0.52, 0.06], [1.0, 1.5, 2.5, 3.0]
    d = fake_folder(tmp_path, {"full": full, "other": other}, eval_ci=0.01)
    assert sweep_report_command(d) == 0
    rows, seeds = csv_rows(d)
    for row, vals in (("full", full), ("other", other)):
        x = np.array(vals)
        lo, hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
        assert float(rows[row]["FID"]) == pytest.approx(x.mean())
        assert float(rows[row]["FID_seed_ci"]) == pytest.approx((hi - lo) / 2)
        assert rows[row]["FID_n"] == str(len(x))
    # every seed's value, with the run's own evaluation interval kept apart from the seed interval
    mine = [r for r in seeds if r["row"] == "full" and r["state"] == "done"]  # seed3 is missing
    assert [float(r["FID"]) for r in mine] == full and [r["run.seed"] for r in mine] == ["0", "1", "2"]
    assert [r["name"] for r in mine] == ["full/seed0", "full/seed1", "full/seed2"]
    assert all(float(r["FID_eval_ci"]) == 0.01 and r["FID_seed_ci"] == "" for r in mine)
    md = (d / "report.md").read_text()
    half = float(rows["full"]["FID_seed_ci"])
    assert f"| full | 7.981 | 3 | **{np.mean(full):.3f} ± {half:.3f}** |" in md  # best mean in bold
    assert "not the within-run evaluation interval" in md and "FID_eval_ci" not in md.split("|")[1]
    assert "Welch's two-sided t-test" in md and "Holm" in md  # the test is named


def test_a_shifted_row_is_marked_and_an_identical_one_is_not(tmp_path):
    base = [1.0, 1.2, 0.9, 1.1]
    d = fake_folder(tmp_path, {
        "full": base, "shifted": [v + 2.0 for v in base], "same": list(base), "one_seed": [5.0, None, None, None],
    })
    assert sweep_report_command(d) == 0
    rows, _ = csv_rows(d)
    p_shift = stats.ttest_ind([v + 2.0 for v in base], base, equal_var=False).pvalue
    assert float(rows["shifted"]["FID_p"]) == pytest.approx(p_shift)
    assert float(rows["shifted"]["FID_diff"]) == pytest.approx(2.0)
    assert float(rows["shifted"]["FID_p_holm"]) == pytest.approx(min(1.0, 2 * p_shift))  # 2 rows tested
    assert rows["shifted"]["FID_significant"] == "true"
    assert rows["same"]["FID_significant"] == "false" and float(rows["same"]["FID_p"]) == pytest.approx(1.0)
    assert rows["one_seed"]["FID_significant"] == "" and rows["one_seed"]["FID_seed_ci"] == ""
    assert rows["full"]["FID_diff"] == ""  # the reference itself
    md = (d / "report.md").read_text()
    table = {ln.split("|")[1].strip(): ln for ln in md.split("## Differences")[0].splitlines() if ln.startswith("| ")}
    assert table["shifted"].rstrip(" |").endswith("*") and "*" not in table["same"].replace("**", "")
    assert "*" not in table["one_seed"].replace("**", "")
    diffs = md.split("## Differences from `full`")[1]
    assert "| shifted | 4 | +2.000 ±" in diffs and "| one_seed | 1 | n < 2: not tested |" in diffs
    assert "fewer than 2 seeds" in diffs and "`one_seed` (n = 1)" in diffs
    # another reference: the marks follow it
    assert sweep_report_command(d, reference="shifted") == 0
    rows, _ = csv_rows(d)
    assert rows["full"]["FID_significant"] == "true" and rows["shifted"]["FID_diff"] == ""
    assert sweep_report_command(d, reference="nope") == 2


def test_holm_turns_a_borderline_mark_off(tmp_path):
    base = [1.0, 2.0, 3.0]
    border = [v + 2.6 for v in base]
    p = stats.ttest_ind(border, base, equal_var=False).pvalue
    assert 0.05 / 3 < p < 0.05  # significant alone, not after Holm over 3 rows
    alone = fake_folder(tmp_path / "a", {"full": base, "border": border})
    assert sweep_report_command(alone) == 0
    rows, _ = csv_rows(alone)
    assert rows["border"]["FID_significant"] == "true" and float(rows["border"]["FID_p_holm"]) == pytest.approx(p)
    crowd = fake_folder(tmp_path / "b", {"full": base, "border": border, "c": list(base), "d": list(base)})
    assert sweep_report_command(crowd) == 0
    rows, _ = csv_rows(crowd)
    assert float(rows["border"]["FID_p"]) == pytest.approx(p)
    assert float(rows["border"]["FID_p_holm"]) == pytest.approx(3 * p)
    assert rows["border"]["FID_significant"] == "false"
    # Holm's step-down itself, and Welch's interval against scipy
    adj = holm({"a": 0.01, "b": 0.04, "c": 0.03})
    assert adj == pytest.approx({"a": 0.03, "c": 0.06, "b": 0.06})
    w = welch(border, base)
    ci = stats.ttest_ind(border, base, equal_var=False).confidence_interval(0.95)
    assert (w.diff - w.half, w.diff + w.half) == pytest.approx((ci.low, ci.high))



def test_rows_without_spread_over_seeds_are_not_tested(tmp_path):
    """0, 0, 0 against 1, 1, 1: Welch's test is undefined (no variance); the row gets no p and no
    mark and leaves Holm's family, so the other rows' correction does not count it."""
    assert math.isnan(welch([1.0, 1.0, 1.0], [0.0, 0.0, 0.0]).p)
    assert welch([1.0, 1.0, 1.0], [1.0, 1.0, 1.0]).p == 1.0
    base = [1.0, 1.0, 1.0]  # the reference has no spread either
    shifted = [4.0, 4.2, 3.9]
    d = fake_folder(tmp_path / "z", {"full": base, "flat": [5.0, 5.0, 5.0], "shifted": shifted})
    assert sweep_report_command(d) == 0
    rows, _ = csv_rows(d)
    assert rows["flat"]["FID_significant"] == "false" and rows["flat"]["FID_p_holm"] in ("", "nan")
    p = stats.ttest_ind(shifted, base, equal_var=False).pvalue
    assert float(rows["shifted"]["FID_p_holm"]) == pytest.approx(p)  # a family of one, not two
    assert "no spread over seeds: not tested" in (d / "report.md").read_text()


# ------------------------------------------------------------------ the replicate axis
def test_replicates_flag_expands_a_two_row_grid_to_six_named_runs(tmp_path, capsys):
    cfg = {"name": "two", "program": "mospa", "method": "grid", "command": ["mospa", "run", "${args_no_hyphens}"],
           "metric": {"name": "val/loss_unweighted", "goal": "minimize"},
           "parameters": {"experiment": {"value": "demo"}, "ablation": {"values": ["full", "no_genre"]}}}
    sweep = parse(cfg)
    assert expand(sweep)[0].name == "full" and len(expand(sweep)) == 2
    runs = expand(sweep, replicates=3)
    assert [r.name for r in runs] == [f"{row}/seed{k}" for row in ("full", "no_genre") for k in range(3)]
    assert [r.params["run.seed"] for r in runs] == [0, 1, 2, 0, 1, 2] and len({r.id for r in runs}) == 6
    assert all(r.overrides[-1] == f"run.seed={r.replicate}" for r in runs)
    f = tmp_path / "two.yaml"
    f.write_text(yaml.safe_dump(cfg, sort_keys=False))
    assert sweep_run_command(f, dry_run=True, replicates=3, out=tmp_path / "out") == 0
    out = capsys.readouterr().out
    assert "6 runs" in out and "2 row(s) x 3 replicate(s) over run.seed" in out
    assert all(f"{r.id}  pending  {r.name}  " in out for r in runs)
    # the file's own axis: run.seed (values, min/max or range), or the one `replicates:` names
    for spec in ({"values": [0, 1, 2]}, {"min": 0, "max": 2}, {"range": 3}):
        own = parse({**cfg, "parameters": {**cfg["parameters"], "run.seed": spec}})
        assert [r.name for r in expand(own)] == [r.name for r in runs]
    other = parse({**cfg, "replicates": "data.synth.seed",
                   "parameters": {**cfg["parameters"], "data.synth.seed": {"range": [5, 7]}}})
    assert [r.name for r in expand(other)] == ["full/seed5", "full/seed6", "no_genre/seed5", "no_genre/seed6"]
    assert [r.name for r in expand(other, replicates=1)] == ["full/seed0", "no_genre/seed0"]
    with pytest.raises(SweepError, match="replicates must name one of the parameters"):
        parse({**cfg, "replicates": "run.sed"})
    with pytest.raises(SweepError, match="positive integer"):
        expand(sweep, replicates=0)
    assert len(expand(load(SWEEPS / "ablation_demo.yaml"))) == 21


def test_the_demo_ablation_file(tmp_path):
    sweep = load(SWEEPS / "ablation_demo.yaml")
    runs = expand(sweep)
    rows = ["full", "demo_no_ssl", "no_genre", "demo_no_mfcc", "steps4", "latent256", "control"]
    assert [r.name for r in runs] == [f"{row}/seed{k}" for row in rows for k in range(3)]
    assert all(r.params["experiment"] == "heard_demo" and r.params["eval.ssl"] == "heard" for r in runs)
    assert all(r.params["run.score_checkpoint"] == "last" for r in runs)  # as make demo scores it
    assert "heard mode (eval.ssl=heard)" in (SWEEPS / "ablation_demo.yaml").read_text().splitlines()[0].lower()
    assert len({r.params["evaluator.path"] for r in runs}) == 1  # one evaluator for every row and seed


# ------------------------------------------------------------------ resuming, with a stand-in program
FAKE = textwrap.dedent('''
    """A stand-in for `mospa run`: eval.json from its row and seed; a marker makes one hang."""
    import json, os, sys, time
    from pathlib import Path

    kv = dict(a.split("=", 1) for a in sys.argv[1:])
    run_dir = Path(kv["run.dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    markers = Path(os.environ["FAKE_MARKERS"])
    tag = f"{kv['ablation']}_{kv['run.seed']}"
    with open(run_dir / "calls.jsonl", "a") as fh:
        fh.write(json.dumps({"args": kv, "job_type": os.environ.get("WANDB_JOB_TYPE")}) + "\\n")
    if (markers / f"hang_{tag}").exists():
        (markers / f"hang_{tag}").unlink()
        (markers / f"hanging_{tag}").write_text(str(os.getpid()))
        time.sleep(60)
    (run_dir / "eval.json").write_text(json.dumps({"protocol": "fake", "rows": [
        {"method": "model", "metrics": {"FID": {"mean": 1.0 + int(kv["run.seed"]), "ci": 0.1}}}]}))
''')


def _calls(run_dir: Path) -> list[dict]:
    path = run_dir / "calls.jsonl"
    return [json.loads(ln) for ln in path.read_text().splitlines()] if path.is_file() else []


def test_a_killed_replicated_sweep_resumes_without_rerunning_finished_seeds(tmp_path, monkeypatch):
    script = tmp_path / "fake_run.py"
    script.write_text(FAKE)
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("FAKE_MARKERS", str(markers))
    f = tmp_path / "rep.yaml"
    f.write_text(yaml.safe_dump({
        "name": "rep", "program": str(script), "method": "grid",
        "command": ["${interpreter}", "${program}", "${args_no_hyphens}"],
        "metric": {"name": "val/loss_unweighted", "goal": "minimize"},
        "parameters": {"ablation": {"values": ["full", "no_genre"]}},
    }, sort_keys=False))
    out = tmp_path / "out"
    sweep_dir = out / "rep"
    (markers / "hang_no_genre_1").write_text("")
    code = (f"import sys; from mospa.sweeps import sweep_run_command; sys.exit(sweep_run_command("
            f"{str(f)!r}, any_program=True, workers=4, replicates=2, out={str(out)!r}))")
    runner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def by_name() -> dict[str, Path]:
        man = json.loads((sweep_dir / "sweep.json").read_text())
        return {r["name"]: sweep_dir / r["id"] for r in man["runs"]}

    def state(p: Path) -> str | None:
        st = p / "status.json"
        return json.loads(st.read_text()).get("state") if st.is_file() else None

    try:
        deadline = time.time() + 30
        while not ((markers / "hanging_no_genre_1").exists() and (sweep_dir / "sweep.json").is_file()
                   and all(state(p) == "done" for n, p in by_name().items() if n != "no_genre/seed1")):
            assert time.time() < deadline and runner.poll() is None, "the runs never got there"
            time.sleep(0.05)
        runner.send_signal(signal.SIGTERM)
        printed, _ = runner.communicate(timeout=30)
    finally:
        if runner.poll() is None:
            runner.kill()
    assert runner.returncode == 130, printed
    runs = by_name()
    assert sorted(runs) == ["full/seed0", "full/seed1", "no_genre/seed0", "no_genre/seed1"]
    st = json.loads((runs["no_genre/seed1"] / "status.json").read_text())
    assert st["state"] == "failed" and st["name"] == "no_genre/seed1" and st["replicate"] == 1

    assert sweep_run_command(f, any_program=True, workers=2, replicates=2, out=out) == 0
    assert json.loads((runs["no_genre/seed1"] / "status.json").read_text())["attempts"] == 2
    assert _calls(runs["no_genre/seed1"])[-1]["args"]["train.resume"] == "last"
    assert all(len(_calls(p)) == 1 for n, p in runs.items() if n != "no_genre/seed1")  # finished seeds: once
    for n, p in runs.items():
        c = _calls(p)[-1]
        assert c["job_type"] == n.split("/")[0] and c["args"]["logger.wandb.group"] == f"rep/{n.split('/')[0]}"
        assert c["args"]["logger.wandb.name"] == n and c["args"]["logger.wandb.tags"] == "[rep]"
    assert sweep_report_command(sweep_dir) == 0
    rows, _ = csv_rows(sweep_dir)
    assert rows["no_genre"]["FID_n"] == "2" and float(rows["no_genre"]["FID"]) == pytest.approx(1.5)


# ------------------------------------------------------------------ wandb's grouped view
def test_the_offline_wandb_run_carries_group_job_type_tag_and_seed(tmp_path, monkeypatch):
    sweep = with_replicates(load(SWEEPS / "ablation_demo.yaml"), None)
    run = next(r for r in expand(sweep) if r.name == "no_genre/seed2")
    run_dir = tmp_path / run.id
    run_dir.mkdir()
    cfg = compose([f"{k}={v}" for k, v in run_args(sweep, run, run_dir)])
    assert cfg.logger.wandb.mode == "offline" and cfg.run.seed == 2
    env = SweepRunner(sweep, [run], tmp_path, console=None)._env(0, run)
    assert env["WANDB_JOB_TYPE"] == "no_genre"
    monkeypatch.setenv("WANDB_JOB_TYPE", env["WANDB_JOB_TYPE"])  # what the run's process gets
    monkeypatch.setenv("WANDB_DIR", str(run_dir))
    try:
        (logger,) = [lg for lg in build_loggers(cfg, run_dir, "x") if type(lg).__name__ == "WandbLogger"]
        exp = logger.experiment
        assert (exp.group, exp.job_type, exp.name) == ("ablation_demo/no_genre", "no_genre", "no_genre/seed2")
        assert list(exp.tags) == ["ablation_demo"] and exp.config["run"]["seed"] == 2
    finally:
        finish_wandb()
    (wb,) = list((run_dir / "wandb").glob("offline-run-*"))
    (path,) = list(wb.glob("*.wandb"))
    (rec,) = [r.run for r in wandb_records(path) if r.WhichOneof("record_type") == "run"][:1]
    assert rec.run_group == "ablation_demo/no_genre" and rec.job_type == "no_genre"
    assert list(rec.tags) == ["ablation_demo"] and rec.display_name == "no_genre/seed2"
