"""eval.ssl=heard (issue 23): the model hears the clip's mono source through its own generated head.

A tiny untrained checkpoint (60-frame windows, hops of 30) scored by ``mospa eval`` on a tiny
synthetic set (with its heard/ side folder) and on a fake SAM set (without one: the
approximation), and the check that heard mode never hands the model the ground truth's audio
features or SSL.
"""

from __future__ import annotations

import importlib.util
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from fakesam import write_fake_sam
from helpers import one_thread  # noqa: F401  (autouse fixture)
from omegaconf import OmegaConf

from mospa.cli import main
from mospa.config import compose

TINY = ["experiment=demo", "model.latent_dim=16", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=32",
        "model.audio_hidden=16", "data.feature_parts=[rms,active]", "data.extract_workers=1", "data.window=60",
        "data.stride=60", "diffusion.steps=8", "diffusion.sample_steps=2", "sample.hop=30"]
EVAL = ["eval.repeats=2", "eval.reference_repeats=2"]
FINITE = ("APD", "MPJPE", "MPJPE_root", "foot_skating", "facing_error_deg", "approach_accuracy")


def _ckpt(path: Path, *over: str) -> Path:
    from mospa.data.audio import feature_dims
    from mospa.training.module import MotionDiffusionModule

    cfg = compose([*TINY, *over])
    module = MotionDiffusionModule(cfg, audio_dim=feature_dims(list(cfg.data.feature_parts)))
    torch.save({"hyper_parameters": {"cfg": OmegaConf.to_container(cfg, resolve=True), "audio_dim": module.audio_dim},
                "state_dict": module.state_dict()}, path)
    return path


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """20 synthetic sequences (2 test clips) with heard/, and an untrained checkpoint for them."""
    from mospa.synth.generate import generate_dataset

    tmp = tmp_path_factory.mktemp("heard_eval")
    root = generate_dataset(tmp / "syn", sequences=20, seed=3, workers=1, progress=False)
    return root, _ckpt(tmp / "tiny.ckpt", f"data.root={root}")


def _eval(ckpt, root, out, *over) -> dict:
    assert main(["eval", "--ckpt", str(ckpt), "--out", str(out), f"data.root={root}", *EVAL, *over]) == 0
    return json.loads((Path(out) / "eval.json").read_text())


def _model(res):
    return next(r for r in res["rows"] if r["method"] == "model")


def test_mospa_eval_heard_labels_the_rows_and_scores_finite_numbers(synth, tmp_path, capsys):
    root, ckpt = synth
    t0 = time.perf_counter()
    world = _eval(ckpt, root, tmp_path / "world", "eval.ssl=world")
    t_world = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = _eval(ckpt, root, tmp_path / "heard", "eval.ssl=heard")
    t_heard = time.perf_counter() - t0
    assert res["ssl_mode"] == "heard" and world["ssl_mode"] == "world"
    assert res["ssl"].startswith("heard (the clip's mono source placed in the world on its path, heard through the "
                                 "generated head; SSL closed-loop; nothing of the ground truth's motion")
    assert "heard/ side folder" in res["ssl"] and "hops of 30 frames" in res["ssl"] and "spherical" in res["ssl"]
    assert res["heard"] == {"approximate": False, "source": res["heard"]["source"], "renderer": "spherical"}
    model = _model(res)
    assert model["ssl"] == "heard" and "nothing of the ground truth" in model["hands"]
    assert _model(world)["ssl"] == "world"
    for key in FINITE:
        assert math.isfinite(model["metrics"][key]["mean"]), key
    assert "swap_opposite_fraction" in model["metrics"]  # the swap test ran (mirrored world path)
    assert "SSL: heard (" in (tmp_path / "heard" / "eval.md").read_text()
    capsys.readouterr()
    with capsys.disabled():
        print(f"\n[heard eval timing] world {t_world:.2f} s (sampling {world['seconds']['sampling']} s), "
              f"heard {t_heard:.2f} s (sampling {res['seconds']['sampling']} s, inputs "
              f"{res['seconds']['heard_inputs']} s)")


def test_heard_mode_never_hands_the_model_the_ground_truth(synth, tmp_path, monkeypatch):
    """With the ground truth's audio features, SSL and motion replaced by NaN for the model
    call, the samples are finite and the same as without; generate_heard is given mono, path and
    genre only, and every denoiser call is fed finite audio and SSL."""
    import mospa.evaluation.protocol as ev
    from mospa.training.module import MotionDiffusionModule

    root, ckpt = synth
    calls, made = [], []
    real_batched = ev.heard_generate_batched

    def spy_batched(module, inputs, **kw):
        calls.append(sorted(inputs))
        out = real_batched(module, inputs, **kw)
        made.append(out.clone())
        return out

    fed = []
    real_generate = MotionDiffusionModule.generate

    def spy_generate(self, cond, **kw):
        fed.append(bool(torch.isfinite(cond["audio"]).all() and torch.isfinite(cond["ssl"]).all()))
        return real_generate(self, cond, **kw)

    monkeypatch.setattr(ev, "heard_generate_batched", spy_batched)
    monkeypatch.setattr(MotionDiffusionModule, "generate", spy_generate)
    clean = _eval(ckpt, root, tmp_path / "a", "eval.ssl=heard")
    clean_made = [m.clone() for m in made]
    made.clear()
    real_inputs = ev._model_inputs

    def poisoned(test, mode):
        nan = {k: torch.full_like(test[k].float(), float("nan")) for k in ("audio", "ssl", "motion")}
        return real_inputs({**test, **nan}, mode)

    monkeypatch.setattr(ev, "_model_inputs", poisoned)
    dirty = _eval(ckpt, root, tmp_path / "b", "eval.ssl=heard")
    assert all(c == ["genre", "mono", "source_world"] for c in calls)
    assert len(calls) == 2 * 5  # two evaluations of: 2 repeats, the swap test, the genre swap's 2
    assert fed and all(fed)
    assert len(made) == len(clean_made) == 5  # 2 repeats, the swap test, the genre swap's 2
    for a, b in zip(clean_made, made):
        assert torch.isfinite(b).all()
        assert torch.equal(a, b)
    assert _model(clean)["metrics"] == _model(dirty)["metrics"]


def test_heard_on_a_set_without_the_side_folder_uses_the_approximation_and_says_so(tmp_path):
    root = tmp_path / "sam"
    write_fake_sam(root, n_train=3, n_val=1, n_test=2, seconds=3.0, sr=30720)
    assert not (root / "heard").exists()
    ckpt = _ckpt(tmp_path / "sam.ckpt", f"data.root={root}")
    res = _eval(ckpt, root, tmp_path / "out", "eval.ssl=heard")
    assert res["heard"]["approximate"] is True
    assert "mono = mean of the recorded ears (approximation" in res["ssl"]
    assert "mono = mean of the recorded ears (approximation" in (tmp_path / "out" / "eval.md").read_text()
    model = _model(res)
    assert model["ssl"] == "heard"
    for key in FINITE:
        assert math.isfinite(model["metrics"][key]["mean"]), key


def test_eval_ssl_heard_is_an_accepted_value_and_a_bogus_one_is_not():
    from mospa.config.validate import check_config
    from mospa.evaluation.protocol import SSL_HANDS, SSL_MODES

    assert SSL_MODES == ("gt", "world", "heard") and set(SSL_HANDS) == set(SSL_MODES)
    check_config(compose(["eval.ssl=heard"]))
    with pytest.raises(Exception, match="eval.ssl"):
        check_config(compose(["eval.ssl=bogus"]))


def _learning():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "learning.py"
    spec = importlib.util.spec_from_file_location("learning_benchmark", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_learning_benchmark_takes_heard_and_ears_only(capsys):
    lb = _learning()
    with pytest.raises(SystemExit) as e:
        lb.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "heard" in text and "--ears-only" in text
    with pytest.raises(SystemExit):
        lb.main(["--ssl", "gt,local"])
    assert "--ssl takes any of gt, world, heard" in capsys.readouterr().err
    assert lb.ears_only_overrides(compose(["experiment=demo"])) == ["diffusion.cond_drop.ssl=1.0"]
    assert lb.ears_only_overrides(compose(["experiment=demo", "model=edge"]))[-1] == "diffusion.cond_drop_together=false"
    for mode in ("gt", "world", "heard"):
        assert lb.hands(mode) and lb.INPUTS[mode]
    assert "ears alone" in lb.hands("heard", ears_only=True)


def test_learning_benchmark_prints_the_rules_row(capsys):
    """The data's rules redrawn (mospa.evaluation.rules) are a row of the main table, in its columns."""
    lb = _learning()
    rules = {"draws": 10, "turn_toward": 0.83, "gt_turn_toward": 0.93, "swap_mirror": 0.76, "turning_share": 0.75,
             "gt_turning_share": 0.72, "mode_turn_toward": 0.92, "mode_turning_share": 0.77, "reproduced_deg": 5e-5}
    heard = {"model": "mospa", "ssl": "heard", "input": "heard", "sample_steps": 4, "train_seed": 0, "turn_toward": 0.5}
    args = type("A", (), {"seed": 1, "sequences": 10, "minutes": None, "steps": 5, "rules": rules})()
    lb.print_table(lb.aggregate([heard]), args, {})
    text = capsys.readouterr().out
    lines = text.splitlines()
    head = next(ln for ln in lines if ln.startswith("| model |")).split(" | ")
    row = next(ln for ln in lines if ln.startswith("| the data's rules, redrawn |")).split(" | ")
    assert len(row) == len(head)
    cells = dict(zip(head, row))
    assert cells["turn-toward"] == "0.83" and cells["GT"] == "0.93" and cells["swap mirror"] == "0.76"
    assert cells["turning share"] == "0.75" and cells["GT share"] == "0.72" and cells["agreement"] == "-"
    assert "would turn toward on 0.92 with turning share 0.77" in text and "5.0e-05 degrees" in text


def test_learning_benchmark_keeps_the_fid_when_the_gt_row_is_dropped(capsys):
    """--ssl heard without gt: the gt row goes, but its embedding metrics (sampled in heard mode)
    move to the heard row of the same seed and steps; sampled in gt mode they go to another row
    of that seed, named by mode; with no row to carry them the gt row stays."""
    lb = _learning()
    ev = {"model": {"FID": {"mean": 3.25, "ci": 0.0}}, "Random training motion": {"FID": {"mean": 1.5, "ci": 0.2}}}
    gt = {"model": "mospa", "ssl": "gt", "sample_steps": 4, "train_seed": 1, "eval": ev, "eval_ssl": "heard"}
    heard = {"model": "mospa", "ssl": "heard", "sample_steps": 4, "train_seed": 1, "turn_toward": 0.5}
    other = {"model": "mospa", "ssl": "heard", "sample_steps": 4, "train_seed": 0, "turn_toward": 0.7}
    rows = [other, gt, heard]
    lb.drop_gt_row(rows, gt)
    assert rows == [other, heard] and heard["eval"] is ev and heard["eval_ssl"] == "heard" and "eval" not in other
    plain = {"model": "mospa", "ssl": "gt", "sample_steps": 4, "train_seed": 0}
    rows = [plain, other]
    lb.drop_gt_row(rows, plain)  # no embedding metrics (--no-eval): only the row goes
    assert rows == [other] and "eval" not in other
    world = {"model": "mospa", "ssl": "world", "sample_steps": 4, "train_seed": 1}
    gt_sampled = {**gt, "eval_ssl": "gt"}
    rows = [gt_sampled, world]  # --ssl world: the FID (sampled in gt mode) goes to the world row, mode named
    lb.drop_gt_row(rows, gt_sampled)
    assert rows == [world] and world["eval"] is ev and world["eval_ssl"] == "gt"
    alone = [gt]
    lb.drop_gt_row(alone, gt)  # nothing to carry it: the gt row stays
    assert alone == [gt]


def test_learning_benchmark_groups_training_seeds(capsys):
    """Rows of three training seeds become one row: each number's mean and 95% t-interval
    equal scipy's, nested numbers (per situation, embedding rows) too, booleans the share of
    seeds, and the body ratios come from each seed's own pair; one seed prints no interval."""
    from scipy import stats

    lb = _learning()
    rng = np.random.default_rng(3)

    def row(ts, tt, fid):
        return {"model": "mospa", "ssl": "heard", "input": "x", "hands": "y", "sample_steps": 4, "train_seed": ts,
                "run_dir": f"r{ts}", "turn_toward": tt, "joint_speed": 0.1 * (ts + 1), "gt_joint_speed": 0.05,
                "speed_ordered": ts != 1, "heard_source": "exact",
                "situations": {"genre": {"dull": {"clips": 4, "turn_toward": tt / 2}}},
                "eval": {"model": {"FID": {"mean": fid, "ci": 0.1}}}}

    tts, fids = rng.uniform(0, 1, 3), rng.uniform(1, 5, 3)
    rows = [row(k, tts[k], fids[k]) for k in range(3)] + [{**row(0, 0.5, 2.0), "ssl": "gt"}]
    grouped = lb.aggregate(rows)
    assert [g["ssl"] for g in grouped] == ["heard", "gt"] and grouped[0]["train_seeds"] == [0, 1, 2]
    g = grouped[0]
    tt = g["turn_toward"]
    half = stats.t.ppf(0.975, 2) * np.std(tts, ddof=1) / np.sqrt(3)
    assert tt["n"] == 3 and tt["mean"] == pytest.approx(tts.mean()) and tt["ci"] == pytest.approx(half)
    assert tt["values"] == pytest.approx(list(tts))
    lo, hi = stats.t.interval(0.95, 2, loc=tts.mean(), scale=stats.sem(tts))
    assert (tt["mean"] - tt["ci"], tt["mean"] + tt["ci"]) == pytest.approx((lo, hi))
    assert g["situations"]["genre"]["dull"]["turn_toward"]["mean"] == pytest.approx(tts.mean() / 2)
    assert g["eval"]["model"]["FID"]["mean"]["mean"] == pytest.approx(fids.mean())
    assert g["joint_speed_ratio"]["values"] == pytest.approx([2.0, 4.0, 6.0])
    assert g["speed_ordered"]["mean"] == pytest.approx(2 / 3) and g["heard_source"] == "exact"
    assert lb.cell(g["speed_ordered"]) == "2/3"
    one = grouped[1]
    assert one["turn_toward"]["n"] == 1 and math.isnan(one["turn_toward"]["ci"]) and lb.cell(one["turn_toward"]) == "0.50"
    assert lb.cell(tt) == f"{tts.mean():.2f} ± {half:.2f}"
    args = type("A", (), {"seed": 1, "sequences": 10, "minutes": None, "steps": 5})()
    lb.print_table(grouped, args, {})
    text = capsys.readouterr().out
    assert "3 training seeds (mean ± 95% t-interval over them)" in text and "| genre: dull | 4 |" in text
    assert f"{fids.mean():.3f} ± {stats.t.ppf(0.975, 2) * np.std(fids, ddof=1) / np.sqrt(3):.3f}" in text


def test_situations_of_a_synthetic_set(tmp_path):
    """The situations the benchmark reports apart, read from the set's own files; a set without
    synthetic.json (real SAM) is refused by name."""
    from mospa.synth.choreography import GENRE_PARAMS
    from mospa.synth.generate import generate_dataset, situations, sound_group
    from mospa.synth.sounds import SOUND_CLASSES

    root = generate_dataset(tmp_path / "syn", sequences=6, seed=11, workers=1, progress=False)
    meta = json.loads((root / "synthetic.json").read_text())
    ids = [it["id"] for it in meta["items"]]
    sit = situations(root, ids)
    assert {k: len(v) for k, v in sit.items()} == {"source": 6, "genre": 6, "sound": 6}
    heard = json.loads((root / "heard" / "heard.json").read_text())["items"]
    for k, it in enumerate(meta["items"]):
        assert sit["genre"][k] == GENRE_PARAMS[it["genre"]].name
        assert sit["sound"][k] == sound_group(it["class"])
        assert sit["source"][k] == ("moving" if heard[it["id"]]["moving"] else "static")
    assert sound_group("explosion") == "sudden" and sound_group("siren") == "alarm"
    assert sound_group("music_beat") == "music" and sound_group("typing") == "everyday"
    assert {sound_group(c) for c in SOUND_CLASSES} <= {"sudden", "alarm", "music", "pleasant", "everyday"}
    with pytest.raises(ValueError, match="no item for clip ids"):
        situations(root, ["nope"])
    with pytest.raises(ValueError, match=r"synthetic.json: missing or unreadable"):
        situations(tmp_path, ids)


def test_ssl_always_dropped_makes_the_samples_ignore_the_ssl():
    from mospa.data.audio import feature_dims
    from mospa.training.module import MotionDiffusionModule

    lb = _learning()
    cfg = compose([*TINY, "diffusion.cond_drop.ssl=1.0"])
    module = MotionDiffusionModule(cfg, audio_dim=feature_dims(list(cfg.data.feature_parts))).eval()
    g = torch.Generator().manual_seed(0)
    cond = {"audio": torch.randn(2, 60, module.audio_dim, generator=g), "ssl": torch.randn(2, 60, 3, generator=g),
            "genre": torch.tensor([0, 1])}
    other = {**cond, "ssl": torch.randn(2, 60, 3, generator=g) * 5}
    sample = lambda c: module.generate(c, generator=torch.Generator().manual_seed(1), steps=2)  # noqa: E731
    assert not torch.equal(sample(cond), sample(other))  # the network reads the SSL ...
    lb.ssl_always_dropped(module)
    a, b = sample(cond), sample(other)
    assert torch.equal(a, b) and np.isfinite(a.numpy()).all()  # ... until it is always dropped
    zero = sample({**cond, "ssl": torch.zeros_like(cond["ssl"])})
    assert torch.equal(a, zero)


def test_heard_reaction_eval_is_deterministic_and_is_reaction_eval_in_heard_mode(synth):
    """heard_reaction_eval scores the same numbers from the same seed (its samples bit-identical),
    and is mospa.evaluation.behaviour.reaction_eval(ssl="heard"): one reaction evaluation for
    every mode, which refuses a mode it does not know."""
    from mospa.data.datamodule import SAMDataModule
    from mospa.evaluation.behaviour import reaction_eval
    from mospa.evaluation.protocol import heard_reaction_eval
    from mospa.generation.sample import load_checkpoint

    root, ckpt = synth
    module = load_checkpoint(ckpt)
    cfg = compose([*TINY, f"data.root={root}"])
    dm = SAMDataModule(cfg.data, cfg.body)
    dm.prepare_data()
    dm.setup("test")
    a = heard_reaction_eval(module, dm, steps=2, seed=5)
    b = heard_reaction_eval(module, dm, steps=2, seed=5)
    assert a["ssl"] == "heard" and torch.equal(a["motion"], b["motion"])
    numeric = [k for k, v in a.items() if isinstance(v, float) and "seconds" not in k]
    assert numeric and all(a[k] == b[k] or (math.isnan(a[k]) and math.isnan(b[k])) for k in numeric)
    c = reaction_eval(module, dm, steps=2, seed=5, ssl="heard")
    assert torch.equal(a["motion"], c["motion"]) and c["hands"] == a["hands"]
    assert all(a[k] == c[k] or (math.isnan(a[k]) and math.isnan(c[k])) for k in numeric)
    with pytest.raises(ValueError, match="ssl must be one of gt, world, heard"):
        reaction_eval(module, dm, steps=2, ssl="local")


def test_headline_reads_the_mode_the_model_row_and_the_reference_rows():
    """The demo's first line: numbers from an evaluate() result of known values, the body
    columns as model / Real motion ratios, '-' for a missing number."""
    from mospa.evaluation.behaviour import headline_from_eval

    def m(**kv):
        return {k: {"mean": v, "ci": 0.1, "n": 3} for k, v in kv.items()}

    result = {"ssl_mode": "heard", "rows": [
        {"method": "Real motion", "metrics": m(turn_toward=0.95, turning_share=0.7, FID=1.2, joint_speed=0.05,
                                               joint_accel=0.5)},
        {"method": "Random training motion", "metrics": m(FID=4.8)},
        {"method": "model", "metrics": m(turn_toward=0.76, swap_mirror=0.62, turning_share=0.6, FID=2.4,
                                         joint_speed=0.1, joint_accel=1.5)},
    ]}
    line = headline_from_eval(result)
    assert line == ("heard mode: turn toward 0.76 (ground truth 0.95), swap mirror 0.62, turning share 0.60 "
                    "(ground truth 0.70), FID 2.40 (Random training motion 4.80), joint speed 2.00x and "
                    "acceleration 3.00x the data's (about the root)")
    del result["rows"][2]["metrics"]["swap_mirror"]
    result["rows"][2]["metrics"]["FID"]["mean"] = math.nan
    line = headline_from_eval({**result, "ssl_mode": "gt"})
    assert line.startswith("gt mode: ") and "swap mirror -," in line and "FID - (Random" in line


def test_learning_benchmark_at_sampling_sets_old_and_new_keys_and_refuses_unknown_ones():
    """--at-sampling on a loaded run: a key of the run's config, or one today's schema gained
    after the run was trained (diffusion.smooth_frames on an old run); a typo is refused."""
    lb = _learning()
    today = compose(["experiment=heard_demo"])
    old = OmegaConf.to_container(today)
    del old["diffusion"]["smooth_frames"]  # a run trained before the key existed
    run = OmegaConf.create(old)
    OmegaConf.set_struct(run, True)
    lb.apply_at_sampling(run, today, ["diffusion.sampler=ddim", "diffusion.smooth_frames=2", "sample.hop=120"])
    assert (run.diffusion.sampler, run.diffusion.smooth_frames, run.sample.hop) == ("ddim", 2, 120)
    with pytest.raises(SystemExit, match="diffusion.smoth_frames"):
        lb.apply_at_sampling(run, today, ["diffusion.smoth_frames=2"])
    with pytest.raises(SystemExit, match="KEY=VALUE"):
        lb.apply_at_sampling(run, today, ["diffusion.sampler"])
