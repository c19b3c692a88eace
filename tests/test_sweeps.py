"""Sweeps: wandb-format files expanded offline, the ablation config group, the resumable
runner (with a fake command), the report, and the Docker image's install steps."""

from __future__ import annotations

import csv
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from mospa.config import ConfigError, compose
from mospa.sweeps import SweepError, expand, load, parse, shard, sweep_report_command, sweep_run_command
from mospa.sweeps.runner import build_command, run_args
from mospa.sweeps.spec import BAYES_MESSAGE, parse_shard, sample_param

REPO = Path(__file__).resolve().parents[1]
SWEEPS = REPO / "sweeps"
ROWS = ["full", "latent256", "heads4", "steps100", "steps4", "no_genre", "no_mfcc", "no_tempogram"]


# ------------------------------------------------------------------ the paper's ablation sweep
def test_ablation_sweep_expands_to_the_paper_rows(tmp_path, capsys):
    sweep = load(SWEEPS / "ablation_paper.yaml")
    assert sweep.method == "grid" and sweep.name == "ablation_paper"
    assert sweep.command == ["mospa", "run", "${args_no_hyphens}"]
    runs = expand(sweep)
    fixed = ["experiment=paper", "data=sam", "trainer=gpu", "logger.wandb.mode=online",
             "evaluator.path=runs/evaluator/evaluator.ckpt"]
    assert [r.overrides for r in runs] == [fixed + [f"ablation={row}"] for row in ROWS]
    assert len({r.id for r in runs}) == 8 and all(re.fullmatch(r"[0-9a-f]{10}", r.id) for r in runs)

    out = tmp_path / "out"
    assert sweep_run_command(SWEEPS / "ablation_paper.yaml", dry_run=True, out=out) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert "8 runs" in lines[0]
    body = [ln.split() for ln in lines[1:]]
    assert [b[0] for b in body] == [r.id for r in runs]
    assert [b[1] for b in body] == ["pending"] * 8
    assert [b[2:] for b in body] == [r.overrides for r in runs]
    assert not out.exists()  # a dry run writes nothing


def _flat(cfg) -> dict:
    c = OmegaConf.to_container(cfg, resolve=True)
    c.pop("choices")
    out = {}

    def walk(d, prefix):
        for k, v in d.items():
            if isinstance(v, dict) and v:
                walk(v, f"{prefix}{k}.")
            else:
                out[f"{prefix}{k}"] = v

    walk(c, "")
    return out


def test_ablation_group_composes_at_the_root():
    cfg = compose(["experiment=paper", "ablation=latent256"])
    assert cfg.model.latent_dim == 256 and cfg.choices.ablation == "latent256"
    assert cfg.model.num_heads == 8 and cfg.trainer.max_epochs == 6000  # the rest is the experiment's
    # The paper's step rows are models trained with N steps, sampled on that same schedule
    # (the release's --diffusion_steps); respacing the 1000-step model is its own row.
    for n in (100, 4):
        steps = compose(["experiment=paper", f"ablation=steps{n}"]).diffusion
        assert steps.steps == n and steps.sample_steps == n
        respaced = compose(["experiment=paper", f"ablation=respaced{n}"]).diffusion
        assert respaced.steps == 1000 and respaced.sample_steps == n
    # no_genre is the release's mask_genre (token kept); token removal is a named variant
    genre = compose(["experiment=paper", "ablation=no_genre"]).model
    assert genre.mask_genre and genre.use_genre
    token = compose(["experiment=paper", "ablation=no_genre_token"]).model
    assert not token.use_genre and not token.mask_genre
    assert compose([]).choices.ablation == "null"
    # the command line still beats the row, and a row that does not exist is named
    assert compose(["experiment=paper", "ablation=latent256", "model.latent_dim=128"]).model.latent_dim == 128
    with pytest.raises(ConfigError, match="latent265"):
        compose(["ablation=latent265"])


def test_each_ablation_row_changes_exactly_one_thing():
    full = _flat(compose(["experiment=paper", "data=sam", "ablation=full"]))
    assert full == _flat(compose(["experiment=paper", "data=sam"]))  # "full" is the experiment itself
    # One thing per row; the step rows' one thing is the diffusion's step count, trained and
    # sampled alike.
    expected = {
        "latent256": {"model.latent_dim": 256},
        "heads4": {"model.num_heads": 4},
        "steps100": {"diffusion.steps": 100, "diffusion.sample_steps": 100},
        "steps4": {"diffusion.steps": 4, "diffusion.sample_steps": 4},
        "respaced100": {"diffusion.sample_steps": 100},
        "respaced4": {"diffusion.sample_steps": 4},
        "no_genre": {"model.mask_genre": True},
        "no_genre_token": {"model.use_genre": False},
        "no_mfcc": {"data.feature_parts": [p for p in full["data.feature_parts"] if p not in ("mfcc", "mfcc_delta")]},
        "no_tempogram": {"data.feature_parts": [p for p in full["data.feature_parts"] if p != "tempogram"]},
    }
    for row, change in expected.items():
        cfg = _flat(compose(["experiment=paper", "data=sam", f"ablation={row}"]))
        changed = {k for k in cfg if cfg[k] != full.get(k)} | {k for k in full if k not in cfg}
        assert changed == set(change), row
        assert {k: cfg[k] for k in change} == change, row


def test_root_group_defaults_list_and_order(tmp_path):
    root = tmp_path / "configs"
    for g in ("data", "experiment", "ablation"):
        (root / g).mkdir(parents=True)
    (root / "config.yaml").write_text("defaults:\n  - data: a\n  - experiment: null\n  - ablation: null\n")
    (root / "data" / "a.yaml").write_text("batch_size: 4\n")
    (root / "data" / "b.yaml").write_text("batch_size: 8\n")
    (root / "experiment" / "e.yaml").write_text("run:\n  seed: 7\nmodel:\n  latent_dim: 64\n")
    (root / "ablation" / "x.yaml").write_text("defaults:\n  - data: b\nmodel:\n  latent_dim: 32\n")
    cfg = compose(["experiment=e", "ablation=x"], root=root)
    assert cfg.model.latent_dim == 32 and cfg.run.seed == 7 and cfg.data.batch_size == 8
    assert compose(["experiment=e", "ablation=x", "data=a"], root=root).data.batch_size == 4


@pytest.mark.parametrize("name", ["ablation_paper.yaml", "hparams.yaml", "smoke.yaml", "baselines.yaml",
                                  "ssl_modes.yaml"])
def test_every_point_of_every_sweep_file_composes(name, tmp_path):
    """Each run's overrides, plus what the runner adds, is a valid mospa config (keys exist)."""
    sweep = load(SWEEPS / name)
    # Every point sets the same keys (the ablation rows are composed one by one above).
    for run in expand(sweep)[:2]:
        pairs = run_args(sweep, run, tmp_path / run.id, resume=True)
        cfg = compose([f"{k}={v}" for k, v in pairs])
        assert cfg.run.dir == str(tmp_path / run.id)
        assert cfg.logger.wandb.group == sweep.name and cfg.logger.wandb.mode == "offline"
        assert cfg.train.resume == "last"


def test_the_ssl_modes_sweep_crosses_models_modes_and_trainings():
    runs = expand(load(SWEEPS / "ssl_modes.yaml"))
    points = {(r.params["model"], r.params["eval.ssl"], float(r.params["data.ssl_hold"])) for r in runs}
    assert points == {(m, s, h) for m in ("mospa", "edge") for s in ("gt", "world") for h in (0.0, 1.0)}


def test_sweep_files_are_plain_wandb_configs():
    allowed = {"name", "description", "program", "command", "method", "metric", "parameters", "run_cap"}
    for path in SWEEPS.glob("*.yaml"):
        cfg = yaml.safe_load(path.read_text())  # what `wandb sweep` reads
        assert set(cfg) <= allowed, path.name
        # a search trains only (no test scoring per point); a grid of rows runs train + eval
        sub = "train" if cfg["method"] in ("random", "bayes") else "run"
        assert cfg["program"] == "mospa" and cfg["command"] == ["mospa", sub, "${args_no_hyphens}"], path.name
        assert cfg["metric"]["name"].startswith("val/"), path.name  # never the test split
        for pname, spec in cfg["parameters"].items():
            assert "parameters" not in spec, (path.name, pname)


# ------------------------------------------------------------------ expansion
def test_random_expansion_is_reproducible_and_seeded():
    sweep = load(SWEEPS / "hparams.yaml")
    a, b, c = expand(sweep, seed=0), expand(sweep, seed=0), expand(sweep, seed=1)
    assert len(a) == sweep.run_cap == 24
    assert [r.overrides for r in a] == [r.overrides for r in b]
    assert [r.id for r in a] != [r.id for r in c]
    assert len({r.id for r in a}) == 24
    lrs = [r.params["optim.lr"] for r in a]
    assert all(3e-5 <= x <= 3e-4 for x in lrs)
    assert min(lrs) < 7e-5 and max(lrs) > 1.5e-4  # spread over the log range
    assert all(0.05 <= r.params["diffusion.cond_drop.audio"] <= 0.3 for r in a)
    assert all(r.params["experiment"] == "paper" for r in a)
    # the sweep's name is part of the seed: the same parameters under another name differ
    other = parse({**sweep.config, "name": "hparams2"})
    assert [r.id for r in expand(other, seed=0)] != [r.id for r in a]


def test_distributions_follow_wandb_semantics():
    import numpy as np

    rng = np.random.default_rng(0)

    def draws(spec, n=300):
        p = parse({"method": "random", "run_cap": 1, "parameters": {"x": spec}}).params[0]
        return p.kind, [sample_param(p, rng) for _ in range(n)]

    kind, xs = draws({"min": 2, "max": 5})
    assert kind == "int_uniform" and set(xs) == {2, 3, 4, 5}
    kind, xs = draws({"min": 0.5, "max": 1.5})
    assert kind == "uniform" and all(0.5 <= x <= 1.5 for x in xs) and isinstance(xs[0], float)
    _, xs = draws({"distribution": "q_uniform", "min": 0, "max": 10, "q": 5})
    assert set(xs) <= {0, 5, 10} and isinstance(xs[0], int)
    _, xs = draws({"distribution": "log_uniform", "min": 0.0, "max": 2.0})  # bounds are logs
    assert all(1.0 <= x <= np.exp(2.0) + 1e-6 for x in xs)
    _, xs = draws({"distribution": "log_uniform_values", "min": 1e-4, "max": 1e-2})
    assert all(1e-4 <= x <= 1e-2 for x in xs) and np.mean(np.array(xs) < 1e-3) == pytest.approx(0.5, abs=0.1)
    _, xs = draws({"distribution": "inv_log_uniform_values", "min": 1.0, "max": 100.0})
    assert all(0.01 - 1e-9 <= x <= 1.0 for x in xs)
    _, xs = draws({"distribution": "normal", "mu": 10.0, "sigma": 0.1})
    assert abs(np.mean(xs) - 10.0) < 0.05
    _, xs = draws({"distribution": "log_normal", "mu": 0.0, "sigma": 0.5})
    assert all(x > 0 for x in xs)
    _, xs = draws({"distribution": "q_normal", "mu": 0, "sigma": 3, "q": 1})
    assert all(isinstance(x, int) for x in xs)
    _, xs = draws({"values": ["a", "b"], "probabilities": [1.0, 0.0]})
    assert set(xs) == {"a"}
    _, xs = draws({"value": 3})
    assert set(xs) == {3}
    # grid enumerates the discrete ones, in file order (first parameter slowest)
    g = parse({"method": "grid", "parameters": {"a": {"values": [1, 2]}, "b": {"min": 0, "max": 2}, "c": {"value": "z"}}})
    assert [r.overrides for r in expand(g)] == [
        [f"a={a}", f"b={b}", "c=z"] for a in (1, 2) for b in (0, 1, 2)
    ]


def test_shards_cover_every_run_exactly_once():
    runs = expand(load(SWEEPS / "hparams.yaml"))
    for n in (1, 2, 3, 5, 7, 30):
        parts = [shard(runs, f"{i}/{n}") for i in range(1, n + 1)]
        ids = [r.id for p in parts for r in p]
        assert sorted(ids) == sorted(r.id for r in runs) and len(ids) == len(set(ids))
        assert shard(runs, f"1/{n}") == shard(runs, f"1/{n}")  # stable
        assert all(p == sorted(p, key=lambda r: r.index) for p in parts)
    assert [r.id for r in shard(runs, "2/3")] == [r.id for r in runs[1::3]]
    for bad in ("0/3", "4/3", "1/0", "a/b", "2"):
        with pytest.raises(SweepError):
            parse_shard(bad)


def test_bayes_is_refused_offline(tmp_path, capsys):
    f = tmp_path / "b.yaml"
    f.write_text(yaml.safe_dump({**yaml.safe_load((SWEEPS / "hparams.yaml").read_text()), "method": "bayes"}))
    assert sweep_run_command(f, out=tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert f"wandb sweep {f}" in err and "wandb agent ENTITY/PROJECT/SWEEP_ID" in err
    assert sweep_run_command(f, dry_run=True, out=tmp_path / "out") == 2
    with pytest.raises(SweepError, match="wandb sweep"):
        expand(load(f))
    assert "bayes" in BAYES_MESSAGE and not (tmp_path / "out").exists()


@pytest.mark.parametrize("config, message", [
    ({"method": "grid", "parameters": {"a": {"value": 1}}, "count": 3}, "unknown top-level key"),
    ({"method": "grd", "parameters": {"a": {"value": 1}}}, "method must be one of"),
    ({"method": "random", "parameters": {"a": {"min": 1, "max": 2}}}, "needs run_cap"),
    ({"method": "random", "run_cap": 2, "parameters": {"a": {"distribution": "log_uniform_values", "min": "3e-5", "max": 1}}},
     "write 3.0e-5"),
    ({"method": "grid", "parameters": {"a": {"value": None}}}, "null"),
    ({"method": "grid", "parameters": {"a": {"parameters": {"b": {"value": 1}}}}}, "flat dotted key"),
    ({"method": "grid", "parameters": {"a": {"min": 0.1, "max": 0.2}}}, "grid needs discrete values"),
    ({"method": "grid", "parameters": {"run.dir": {"value": "x"}}}, "set by the runner"),
    ({"method": "random", "run_cap": 1, "parameters": {"a": {"values": [1, 2], "probabilities": [0.5, 0.6]}}}, "sum to"),
])
def test_bad_sweep_files_say_what_is_wrong(config, message):
    with pytest.raises(SweepError, match=message):
        expand(parse(config))


def test_command_template_fills_wandb_macros(tmp_path):
    sweep = parse({"method": "grid", "program": "train.py",
                   "command": ["${env}", "${interpreter}", "${program}", "--flag", "${args}"],
                   "parameters": {"a.b": {"values": [1]}, "c": {"value": True}}})
    run = expand(sweep)[0]
    cmd = build_command(sweep, run_args(sweep, run, tmp_path / "r"), tmp_path / "r")
    assert cmd[:3] == [sys.executable, "train.py", "--flag"]
    assert cmd[3:5] == ["--a.b=1", "--c=true"] and f"--run.dir={tmp_path / 'r'}" in cmd
    s2 = parse({"method": "grid", "command": ["mospa", "run", "${args_no_hyphens}"], "parameters": {"x": {"value": 2}}})
    cmd = build_command(s2, run_args(s2, expand(s2)[0], tmp_path / "r", ["data.root=/d"], resume=True), tmp_path / "r")
    assert cmd[:4] == [sys.executable, "-m", "mospa.cli", "run"]
    assert cmd[4:] == ["x=2", "data.root=/d", f"run.dir={tmp_path / 'r'}", "logger.wandb.group=sweep",
                       "logger.wandb.mode=offline", "train.resume=last"]
    s3 = parse({"method": "grid", "command": ["mospa", "run"], "parameters": {"x": {"value": 2}}})
    with pytest.raises(SweepError, match="no arguments macro"):
        build_command(s3, run_args(s3, expand(s3)[0], tmp_path), tmp_path)


# ------------------------------------------------------------------ the runner, with a fake command
FAKE = textwrap.dedent('''
    """A stand-in for `mospa run`: writes eval.json from its overrides; markers make it misbehave."""
    import json, os, sys, time
    from pathlib import Path

    kv = dict(a.split("=", 1) for a in sys.argv[1:])
    run_dir = Path(kv["run.dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    markers = Path(os.environ["FAKE_MARKERS"])
    x = int(kv["model.latent_dim"])
    t0 = time.time()
    with open(run_dir / "calls.jsonl", "a") as fh:
        fh.write(json.dumps({"args": kv, "gpu": os.environ.get("CUDA_VISIBLE_DEVICES"), "pid": os.getpid(),
                             "t0": t0}) + "\\n")
    print(f"fake training latent={x}", flush=True)
    if (markers / f"crash_once_{x}").exists():
        (markers / f"crash_once_{x}").unlink()
        print("CRASH-ONCE: simulated crash half way", flush=True)
        sys.exit(3)
    if (markers / f"crash_always_{x}").exists():
        for i in range(20):
            print(f"noise line {i}")
        print("boom: this run always crashes", flush=True)
        sys.exit(1)
    if (markers / f"hang_{x}").exists():
        (markers / f"hang_{x}").unlink()
        (markers / f"hanging_{x}").write_text(str(os.getpid()))
        time.sleep(60)
    time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
    (run_dir / "eval.json").write_text(json.dumps({"protocol": "fake", "rows": [
        {"method": "Real motion", "metrics": {"Diversity": {"mean": 10.0, "ci": 0.1}}},
        {"method": "model", "metrics": {
            "FID": {"mean": 100.0 / x, "ci": 0.5},
            "R@1": {"mean": x / 100.0, "ci": 0.01},
            "Diversity": {"mean": {32: 9.0, 40: 9.9, 48: 10.6}[x], "ci": 0.2},  # 40 closest to real, 48 highest
            "FID_pooled": {"mean": 100.0 / x, "ci": float("nan")},
        }},
    ]}))
    print("fake done", flush=True)
''')


@pytest.fixture
def fake_sweep(tmp_path, monkeypatch):
    script = tmp_path / "fake_run.py"
    script.write_text(FAKE)
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("FAKE_MARKERS", str(markers))
    monkeypatch.setenv("FAKE_SLEEP", "0")
    f = tmp_path / "fake.yaml"
    f.write_text(yaml.safe_dump({
        "name": "fake", "program": str(script), "method": "grid",
        "command": ["${interpreter}", "${program}", "${args_no_hyphens}"],
        "metric": {"name": "val/loss_unweighted", "goal": "minimize"},
        "parameters": {"experiment": {"value": "demo"}, "model.latent_dim": {"values": [32, 40, 48]}},
    }, sort_keys=False))
    return f, markers, tmp_path / "out" / "fake"


def _calls(run_dir: Path) -> list[dict]:
    path = run_dir / "calls.jsonl"
    return [json.loads(ln) for ln in path.read_text().splitlines()] if path.is_file() else []


def _runs(sweep_dir: Path) -> dict[int, Path]:
    man = json.loads((sweep_dir / "sweep.json").read_text())
    return {r["params"]["model.latent_dim"]: sweep_dir / r["id"] for r in man["runs"]}


def test_runner_runs_in_parallel_pins_gpus_and_resumes(fake_sweep, monkeypatch, capsys):
    f, markers, sweep_dir = fake_sweep
    monkeypatch.setenv("FAKE_SLEEP", "0.6")
    assert sweep_run_command(f, any_program=True, workers=2, gpus="0,1", out=sweep_dir.parent) == 0
    out = capsys.readouterr().out
    runs = _runs(sweep_dir)
    assert len({p.name for p in runs.values()}) == 3
    calls = {x: _calls(p) for x, p in runs.items()}
    for x, p in runs.items():
        st = json.loads((p / "status.json").read_text())
        assert st["state"] == "done" and st["attempts"] == 1 and st["returncode"] == 0
        assert st["overrides"] == ["experiment=demo", f"model.latent_dim={x}"]
        assert (p / "eval.json").is_file() and "fake done" in (p / "log.txt").read_text()
        (c,) = calls[x]
        assert c["args"]["run.dir"] == str(p) and c["args"]["logger.wandb.group"] == "fake"
        assert "train.resume" not in c["args"]
    assert {c[0]["gpu"] for c in calls.values()} == {"0", "1"}
    starts = sorted(c[0]["t0"] for c in calls.values())
    assert starts[1] - starts[0] < 0.5  # two at once (each sleeps 0.6 s)
    assert "3 done, 0 failed" in out

    # the same command again: everything is done, nothing runs
    monkeypatch.setenv("FAKE_SLEEP", "0")
    assert sweep_run_command(f, any_program=True, workers=2, out=sweep_dir.parent) == 0
    assert "0 done, 0 failed, 3 skipped" in capsys.readouterr().out
    assert all(len(_calls(p)) == 1 for p in runs.values())


def test_crash_is_retried_on_rerun_with_resume_and_only_it(fake_sweep, capsys):
    f, markers, sweep_dir = fake_sweep
    (markers / "crash_once_40").write_text("")
    assert sweep_run_command(f, any_program=True, workers=2, out=sweep_dir.parent, retries=0) == 1
    out = capsys.readouterr().out
    runs = _runs(sweep_dir)
    crashed = runs[40]
    st = json.loads((crashed / "status.json").read_text())
    assert st["state"] == "failed" and st["returncode"] == 3 and st["attempts"] == 1
    assert json.loads((runs[32] / "status.json").read_text())["state"] == "done"
    assert crashed.name in out and "CRASH-ONCE: simulated crash half way" in out  # its log tail
    assert "2 done, 1 failed" in out

    assert sweep_run_command(f, any_program=True, workers=2, out=sweep_dir.parent) == 0
    out = capsys.readouterr().out
    assert "1 done, 0 failed, 2 skipped" in out
    st = json.loads((crashed / "status.json").read_text())
    assert st["state"] == "done" and st["attempts"] == 2 and [h["returncode"] for h in st["history"]] == [3, 0]
    assert st["history"][1]["resumed"] is True and st["history"][0]["started"] <= st["history"][1]["started"]
    calls = _calls(crashed)
    assert len(calls) == 2 and "train.resume" not in calls[0]["args"] and calls[1]["args"]["train.resume"] == "last"
    assert len(_calls(runs[32])) == 1 and len(_calls(runs[48])) == 1  # the others never ran again
    log = (crashed / "log.txt").read_text()
    assert log.count("===== ") == 4 and "attempt 2 (resume)" in log  # both attempts, appended


def test_a_crashing_run_does_not_stop_the_others(fake_sweep, capsys):
    f, markers, sweep_dir = fake_sweep
    (markers / "crash_always_32").write_text("")
    assert sweep_run_command(f, any_program=True, workers=1, out=sweep_dir.parent, retries=1) == 1
    out = capsys.readouterr().out
    runs = _runs(sweep_dir)
    st = json.loads((runs[32] / "status.json").read_text())
    assert st["state"] == "failed" and st["attempts"] == 2  # one retry in this invocation
    assert _calls(runs[32])[1]["args"]["train.resume"] == "last"
    for x in (40, 48):
        assert json.loads((runs[x] / "status.json").read_text())["state"] == "done"
    assert "2 done, 1 failed" in out and "boom: this run always crashes" in out and "noise line 19" in out
    assert "noise line 5" not in out  # only the last lines of the log
    # the report still covers the rest and lists the failure
    assert sweep_report_command(sweep_dir) == 0
    md = (sweep_dir / "report.md").read_text()
    assert f"`{runs[32].name}` failed: exit code 1" in md.split("## Missing or failed runs")[1]


def test_a_run_killed_half_way_is_finished_on_the_rerun(fake_sweep, tmp_path):
    f, markers, sweep_dir = fake_sweep
    (markers / "hang_48").write_text("")
    code = (f"import sys; from mospa.sweeps import sweep_run_command; "
            f"sys.exit(sweep_run_command({str(f)!r}, any_program=True, workers=3, out={str(sweep_dir.parent)!r}))")
    runner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.time() + 30

        def others_done():
            if not (sweep_dir / "sweep.json").is_file():
                return False
            runs = _runs(sweep_dir)
            return all((runs[x] / "status.json").is_file() and
                       json.loads((runs[x] / "status.json").read_text())["state"] == "done" for x in (32, 40))

        while not ((markers / "hanging_48").exists() and others_done()):
            assert time.time() < deadline and runner.poll() is None, "the runs never got there"
            time.sleep(0.05)
        child = int((markers / "hanging_48").read_text())
        runner.send_signal(signal.SIGTERM)  # machine going down, docker stop, ...
        out, _ = runner.communicate(timeout=30)
    finally:
        if runner.poll() is None:
            runner.kill()
    assert runner.returncode == 130, out
    with pytest.raises(ProcessLookupError):
        os.kill(child, 0)  # its subprocess went with it
    runs = _runs(sweep_dir)
    st = json.loads((runs[48] / "status.json").read_text())
    assert st["state"] == "failed" and st["error"] == "interrupted" and not (runs[48] / "eval.json").exists()

    assert sweep_run_command(f, any_program=True, workers=2, out=sweep_dir.parent) == 0
    st = json.loads((runs[48] / "status.json").read_text())
    assert st["state"] == "done" and st["attempts"] == 2
    assert _calls(runs[48])[-1]["args"]["train.resume"] == "last"
    assert all(len(_calls(runs[x])) == 1 for x in (32, 40))


def test_report_marks_the_best_and_plots(fake_sweep, capsys):
    f, markers, sweep_dir = fake_sweep
    assert sweep_run_command(f, any_program=True, workers=2, out=sweep_dir.parent) == 0
    runs = _runs(sweep_dir)
    capsys.readouterr()
    assert sweep_report_command(sweep_dir) == 0
    printed = capsys.readouterr().out
    md = (sweep_dir / "report.md").read_text()
    table = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert table[0] == "| run | model.latent_dim | FID | R@1 | Diversity | FID_pooled |"  # only the varying key
    assert table[2].startswith("| real motion |") and "10.000 ± 0.100" in table[2]
    rows = {ln.split("|")[2].strip(): ln for ln in table[3:]}
    assert set(rows) == {"32", "40", "48"} and rows["32"].startswith(f"| {runs[32].name} |")
    assert "**2.083 ± 0.500**" in rows["48"]  # FID: lowest is best
    assert "**0.480 ± 0.010**" in rows["48"]  # R@1: highest is best
    assert "**9.900 ± 0.200**" in rows["40"] and "**10.600" not in rows["48"]  # Diversity: closest to real (10.0)
    assert "3.125 ± 0.500" in rows["32"] and "**3.125" not in rows["32"]
    assert "| 2.083 |" in rows["48"].replace("**", "")  # a NaN CI is left out, not printed
    assert "None." in md.split("## Missing or failed runs")[1]
    assert table[0] in printed
    with open(sweep_dir / "report.csv") as fh:
        csv_rows = list(csv.DictReader(fh))
    assert [r["run"] for r in csv_rows] == ["real motion", runs[32].name, runs[40].name, runs[48].name]
    by = {r["model.latent_dim"]: r for r in csv_rows[1:]}
    assert float(by["32"]["FID"]) == pytest.approx(3.125) and float(by["32"]["FID_ci"]) == 0.5
    assert by["48"]["best_in"] == "FID;R@1;FID_pooled" and by["40"]["best_in"] == "Diversity"
    for name in ("FID", "R_1", "Diversity"):
        png = sweep_dir / "plots" / f"{name}.png"
        assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_directions_agree_with_the_evaluation():
    from mospa.evaluation.protocol import LOWER_IS_BETTER
    from mospa.sweeps.summary import metric_goal

    assert {m: metric_goal(m) for m in LOWER_IS_BETTER} == {m: "min" for m in LOWER_IS_BETTER}
    names = ("R@1", "R@3", "approach_accuracy", "swap_opposite_fraction", "Diversity", "APD", "FID", "facing_error_last_deg",
             "genre_swap_gap", "genre_swap_faster")
    assert [metric_goal(m) for m in names] == ["max", "max", "max", "max", "real", "real", "min", "min", "max", "max"]


def test_report_lists_missing_runs_and_ablation_rows(tmp_path, capsys):
    """An ablation-style folder: the setting is the row name, the paper's FID sits beside it, and
    runs with no results are listed."""
    d = tmp_path / "ablation_paper"
    runs = expand(load(SWEEPS / "ablation_paper.yaml"))
    d.mkdir()
    (d / "sweep.json").write_text(json.dumps({"name": "ablation_paper", "runs": [r.to_json() for r in runs]}))
    for i, r in enumerate(runs[:3]):
        (d / r.id).mkdir()
        (d / r.id / "status.json").write_text(json.dumps({"state": "done", "params": r.params}))
        (d / r.id / "eval.json").write_text(json.dumps({"protocol": "p", "rows": [
            {"method": "model", "metrics": {"FID": {"mean": 8.0 + i, "ci": 0.1}, "agreement": {"mean": 0.5, "ci": 0.0}}}]}))
    assert sweep_report_command(d) == 0
    md = (d / "report.md").read_text()
    assert "| run | ablation | paper FID | FID | agreement |" in md
    assert f"| {runs[1].id} | latent256 | 9.226 | 9.000 ± 0.100 |" in md
    assert "**8.000 ± 0.100**" in md and md.count("**0.500 ± 0.000**") == 3  # ties all marked
    missing = md.split("## Missing or failed runs")[1]
    assert all(f"`{r.id}` missing" in missing for r in runs[3:]) and "ablation=no_tempogram" in missing
    assert sweep_report_command(tmp_path / "nope") == 2
    assert sweep_report_command(tmp_path) == 2 and "ablation_paper" in capsys.readouterr().err


def test_baselines_sweep_is_table_2(tmp_path):
    """One run per method; the report shows the method and the paper's Table-2 FID beside it."""
    sweep = load(SWEEPS / "baselines.yaml")
    runs = expand(sweep)
    assert [r.params["model"] for r in runs] == ["edge", "popdg", "lodge", "bailando", "mospa"]
    for r in runs:
        cfg = compose([f"{k}={v}" for k, v in run_args(sweep, r, tmp_path / r.id, resume=True)])
        assert cfg.model.name == r.params["model"] and cfg.choices["experiment"] == "demo"
    # a user's experiment=paper after the file's values wins (the runner appends overrides)
    paper = compose([f"{k}={v}" for k, v in run_args(sweep, runs[0], tmp_path / "p", resume=True)] + ["experiment=paper"])
    assert paper.model.latent_dim == 512 and paper.model.num_layers == 8 and paper.data.batch_size == 128
    d = tmp_path / "baselines"
    d.mkdir()
    (d / "sweep.json").write_text(json.dumps({"name": "baselines", "runs": [r.to_json() for r in runs]}))
    for i, r in enumerate(runs):
        (d / r.id).mkdir()
        (d / r.id / "status.json").write_text(json.dumps({"state": "done", "params": r.params}))
        (d / r.id / "eval.json").write_text(json.dumps({"protocol": "p", "rows": [
            {"method": "model", "metrics": {"FID": {"mean": 10.0 - i, "ci": 0.5}}},
            {"method": "real", "metrics": {"FID": {"mean": 0.0, "ci": 0.0}}}]}))
    assert sweep_report_command(d) == 0
    md = (d / "report.md").read_text()
    assert "| run | model | paper FID | FID |" in md
    assert f"| {runs[2].id} | lodge | 102.289 | 8.000 ± 0.500 |" in md
    assert f"| {runs[4].id} | mospa | 7.981 | **6.000 ± 0.500** |" in md
    assert (d / "plots" / "FID.png").is_file()
    assert "no choice among them was made on it" in md  # a grid of rows selects nothing


# ------------------------------------------------------------------ no selection on the test split
def test_sweeps_refuse_selecting_on_the_test_split():
    hp = load(SWEEPS / "hparams.yaml")
    assert hp.metric == {"name": "val/FID", "goal": "minimize"} and hp.command[:2] == ["mospa", "train"]
    run = expand(hp)[0]
    assert run.params["train.evaluator"] == run.params["evaluator.path"]  # val/FID needs the evaluator
    base = {"method": "grid", "parameters": {"a": {"value": 1}}}
    with pytest.raises(SweepError, match="not a validation metric"):
        parse({**base, "metric": {"name": "eval/FID", "goal": "minimize"}})
    with pytest.raises(SweepError, match="must not score the test split"):
        parse({"method": "random", "run_cap": 1, "command": ["mospa", "run", "${args_no_hyphens}"],
               "metric": {"name": "val/FID"}, "parameters": {"a": {"value": 1}}})
    parse({**base, "command": ["mospa", "run", "${args_no_hyphens}"], "metric": {"name": "val/FID"}})  # a grid may


FAKE_TRAIN = textwrap.dedent('''
    """A stand-in for `mospa train`: logs val/FID per epoch into metrics.csv, no eval.json."""
    import csv, sys
    from pathlib import Path

    kv = dict(a.split("=", 1) for a in sys.argv[1:])
    run_dir = Path(kv["run.dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    lr = float(kv["optim.lr"])
    with open(run_dir / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["epoch", "step", "val/FID", "train/loss_epoch"])
        w.writeheader()
        w.writerow({"epoch": 0, "step": 1, "val/FID": 50.0, "train/loss_epoch": 1.0})
        w.writerow({"epoch": 1, "step": 3, "train/loss_epoch": 0.5})
        w.writerow({"epoch": 1, "step": 3, "val/FID": 1000.0 * lr})  # the last value counts
    (run_dir / "config.yaml").write_text("run:\\n  score_checkpoint: last\\n")
''')


def test_a_search_trains_ranks_on_validation_and_scores_the_test_split_once(tmp_path, capsys):
    script = tmp_path / "fake_train.py"
    script.write_text(FAKE_TRAIN)
    f = tmp_path / "search.yaml"
    f.write_text(yaml.safe_dump({
        "name": "search", "program": str(script), "method": "random", "run_cap": 3,
        "command": ["${interpreter}", "${program}", "${args_no_hyphens}"],
        "metric": {"name": "val/FID", "goal": "minimize"},
        "parameters": {"evaluator.path": {"value": "ev.ckpt"},
                       "optim.lr": {"distribution": "log_uniform_values", "min": 1.0e-5, "max": 1.0e-3}},
    }, sort_keys=False))
    out = tmp_path / "out"
    assert sweep_run_command(f, any_program=True, out=out) == 0  # done without eval.json: the val metric is there
    d = out / "search"
    man = json.loads((d / "sweep.json").read_text())
    lrs = {r["id"]: r["params"]["optim.lr"] for r in man["runs"]}
    chosen = min(lrs, key=lrs.get)  # val/FID = 1000 lr, the last logged value
    assert not any((d / i / "eval.json").exists() for i in lrs)
    assert sweep_run_command(f, any_program=True, out=out) == 0 and "3 done before" in capsys.readouterr().out
    assert sweep_report_command(d) == 0
    md = (d / "report.md").read_text()
    assert "| run | optim.lr | val/FID |" in md
    assert f"`{chosen}`" in md.split("## Selection and the test split")[1].split("\n\n")[1]
    assert f"**{1000.0 * lrs[chosen]:.3f}**" in md
    note = md.split("## Selection and the test split")[1]
    assert "the test split is scored once" in note
    assert f"mospa eval --ckpt {d / chosen / 'checkpoints' / 'last.ckpt'} --evaluator ev.ckpt --out {d / chosen / 'test'}" in note
    # once it is scored, the report shows that one result
    (d / chosen / "test").mkdir()
    (d / chosen / "test" / "eval.json").write_text(json.dumps({"protocol": "p", "rows": [
        {"method": "model", "metrics": {"FID": {"mean": 7.5, "ci": 0.2}}}]}))
    assert sweep_report_command(d) == 0
    assert f"scored once for `{chosen}`" in (d / "report.md").read_text() and "FID 7.500 ± 0.200" in capsys.readouterr().out


# ------------------------------------------------------------------ the Docker image
def _makefile_install_steps() -> list[str]:
    text = (REPO / "Makefile").read_text()
    uv = re.search(r"^UV := (.*?)(?<!\\)$", text, re.S | re.M).group(1).replace("\\\n", " ")
    recipe = text.split("$(STAMP): pyproject.toml", 1)[1].split("\n\n", 1)[0].replace("$(UV)", uv)
    return [ln.strip() for ln in recipe.splitlines() if "pip install" in ln]


def _dockerfile_instructions() -> list[tuple[str, str]]:
    text = (REPO / "docker" / "Dockerfile").read_text()
    text = re.sub(r"\\\n", " ", text)
    out = []
    for ln in text.splitlines():
        ln = ln.strip()
        if ln and not ln.startswith("#"):
            op, _, rest = ln.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def _install_targets(command: str) -> list[str]:
    """What a `pip install ...` installs: its requirement words, flags and shell expansions dropped."""
    words = shlex.split(command.split("pip install", 1)[1])
    out, skip = [], False
    for w in words:
        if skip:
            skip = False
            continue
        if w in ("--index-url", "--extra-index-url", "-i", "--find-links", "-f", "--python"):
            skip = True
        elif w == "-e":
            out.append("-e")
        elif w.startswith("-") or "$" in w:
            continue
        elif out and out[-1] == "-e":
            out[-1] = f"-e {w}"
        else:
            out.append(w)
    return out


def test_dockerfile_installs_what_the_makefile_venv_installs():
    make = [t for step in _makefile_install_steps() for t in _install_targets(step)]
    instr = _dockerfile_instructions()
    runs = [rest for op, rest in instr if op == "RUN"]
    docker = [t for r in runs for part in r.split("&&") if "pip install" in part for t in _install_targets(part)]
    assert make[1:] == ["torch==2.13.0", "-e .[dev,live,hrtf]"] and re.fullmatch(r"uv==[\d.]+", make[0]), make
    assert [s.split(" install", 1)[0].split("/")[-1] for s in _makefile_install_steps()] == ["pip", "uv pip", "uv pip"]
    assert docker == make  # same things, same order (torch pinned before the package)
    torch_make = re.search(r"torch==([\w.+]+)", " ".join(_makefile_install_steps())).group(1)
    assert re.findall(r"torch==([\w.+]+)", " ".join(runs)) == [torch_make]
    entry = [rest for op, rest in instr if op == "ENTRYPOINT"]
    assert len(entry) == 1 and json.loads(entry[0]) == ["mospa"]
    base = [rest for op, rest in instr if op == "FROM"]
    assert len(base) == 1 and re.fullmatch(r"[\w./-]+:\d[\w.-]*", base[0]), base  # a pinned tag
    assert "3.11" in base[0]  # the Makefile's Python


# ------------------------------------------------------------------ the real thing
@pytest.mark.slow
def test_smoke_sweep_end_to_end_with_mospa_run(tmp_path, monkeypatch, capsys):
    """sweeps/smoke.yaml with the real `mospa run`: two demo-size runs on two workers, then the report."""
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "sweeps"
    rc = sweep_run_command(SWEEPS / "smoke.yaml", workers=2, out=out, retries=0)
    printed = capsys.readouterr().out
    sweep_dir = out / "smoke"
    runs = _runs_any(sweep_dir)
    if rc != 0:
        tails = "\n".join(f"--- {p.name}\n" + "\n".join((p / "log.txt").read_text().splitlines()[-30:])
                          for p in runs if (p / "log.txt").is_file())
        pytest.fail(f"smoke sweep failed (rc {rc}):\n{printed}\n{tails}")
    assert len(runs) == 2
    for p in runs:
        ev = json.loads((p / "eval.json").read_text())
        model = next(r for r in ev["rows"] if r["method"] == "model")
        assert model["metrics"] and (p / "checkpoints" / "last.ckpt").is_file()
        cfg = yaml.safe_load((p / "config.yaml").read_text())
        assert cfg["run"]["dir"] == str(p) and cfg["logger"]["wandb"]["group"] == "smoke"
    assert sweep_run_command(SWEEPS / "smoke.yaml", workers=2, out=out) == 0  # all skipped
    assert "2 skipped" in capsys.readouterr().out
    assert sweep_report_command(sweep_dir) == 0
    md = (sweep_dir / "report.md").read_text()
    assert "| run | model.latent_dim |" in md and list((sweep_dir / "plots").glob("*.png"))


def _runs_any(sweep_dir: Path) -> list[Path]:
    man = json.loads((sweep_dir / "sweep.json").read_text())
    return [sweep_dir / r["id"] for r in man["runs"]]
