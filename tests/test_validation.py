"""Values out of range are refused before any work, as one `mospa: error:` line naming the key,
flag or file and what is accepted (issue 21): config ranges (mospa.config.validate), the source
files of `mospa sample`, and `mospa live`'s --rate / --host / --port."""

from __future__ import annotations

import errno
import socket
import time

import numpy as np
import pytest

from mospa.cli import main
from mospa.config import ConfigError, compose, groups
from mospa.config.validate import check_config
from test_bad_input import _refused, junk_ckpt, wavs  # noqa: F401  (fixtures)

# ---------------------------------------------------------------- config ranges
BAD_CONFIG = [
    (["optim.lr=nan"], "optim.lr=nan", "finite number > 0"),
    (["optim.lr=-1"], "optim.lr=-1", "finite number > 0"),
    (["optim.lr=0"], "optim.lr=0", "finite number > 0"),
    (["data.batch_size=0"], "data.batch_size=0", ">= 1"),
    (["model.latent_dim=128", "model.num_heads=3"], "model.num_heads=3", "model.latent_dim=128"),
    (["trainer.max_steps=-5"], "trainer.max_steps=-5", "-1 (no limit)"),
    (["trainer.max_epochs=-3"], "trainer.max_epochs=-3", "-1 (no limit)"),
    (["data.ssl_hold=2"], "data.ssl_hold=2", "[0, 1]"),
    (["data.ssl_hold_start=-0.5"], "data.ssl_hold_start=-0.5", "[0, 1]"),
    (["data.mirror_augment=1.5"], "data.mirror_augment=1.5", "[0, 1]"),
    (["eval.ssl=bogus"], "eval.ssl=bogus", "gt, world"),
    (["data.window=0"], "data.window=0", ">= 1"),
    (["data.stride=-2"], "data.stride=-2", ">= 1"),
    (["data.fps=0"], "data.fps=0", ">= 1"),
    (["data.num_workers=-1"], "data.num_workers=-1", ">= 0"),
    (["model.dropout=1.0"], "model.dropout=1", "[0, 1)"),
    (["model.attn_dropout=-0.1"], "model.attn_dropout=-0.1", "[0, 1)"),
    (["diffusion.cond_drop.audio=1.5"], "diffusion.cond_drop.audio=1.5", "[0, 1]"),
    (["diffusion.sample_steps=2000"], "diffusion.sample_steps=2000", "diffusion.steps=1000"),
    (["optim.ema_decay=inf"], "optim.ema_decay=inf", "[0, 1]"),
    (["optim.betas=[0.9,1.5]"], "optim.betas.1=1.5", "[0, 1)"),
    (["evaluator.motion_heads=3"], "evaluator.motion_heads=3", "evaluator.motion_latent=512"),
]


@pytest.fixture
def no_work(tmp_path, monkeypatch):
    """Overrides that point every place a command would read or write into tmp_path, at data
    that does not exist: a check that runs too late shows as that data's error, not as work."""
    monkeypatch.chdir(tmp_path)
    return [f"data.root={tmp_path / 'no_data'}", f"data.synth.dir={tmp_path / 'synth'}",
            "logger.wandb.enabled=false"]


@pytest.mark.parametrize("overrides, key, accepted", BAD_CONFIG, ids=[" ".join(c[0]) for c in BAD_CONFIG])
def test_train_refuses_config_out_of_range_before_any_work(capsys, tmp_path, no_work, overrides, key, accepted):
    run = tmp_path / "r"
    line = _refused(capsys, ["train", f"run.dir={run}", *no_work, *overrides], key, accepted)
    assert "no_data" not in line
    assert not run.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written anywhere


@pytest.mark.parametrize("command", ["train-evaluator", "run"])
def test_other_training_commands_refuse_config_out_of_range(capsys, tmp_path, no_work, command):
    run = tmp_path / "r"
    _refused(capsys, [command, f"run.dir={run}", *no_work, "optim.lr=nan", "evaluator.lr=-1"],
             "=", "finite number > 0")
    _refused(capsys, [command, f"run.dir={run}", *no_work, "data.batch_size=0"], "data.batch_size=0", ">= 1")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_eval_refuses_config_out_of_range_before_the_checkpoint(capsys, tmp_path, no_work, junk_ckpt):
    out = tmp_path / "e"
    _refused(capsys, ["eval", "--ckpt", junk_ckpt, "--out", out, *no_work, "eval.ssl=bogus"], "eval.ssl=bogus",
             "gt, world")
    _refused(capsys, ["eval", "--ckpt", junk_ckpt, "--out", out, *no_work, "eval.floor_percentile=150"],
             "eval.floor_percentile=150", "[0, 100]")
    assert not out.exists()


def test_accepted_edges_pass():
    for overrides in (["trainer.max_steps=-1"], ["trainer.max_epochs=-1"], ["trainer.max_epochs=null"],
                      ["trainer.max_steps=0"], ["data.ssl_hold=1", "data.ssl_hold_start=0"],
                      ["data.mirror_augment=1"], ["model.dropout=0"], ["optim.lr=1e-9"], ["data.num_workers=0"],
                      ["model.latent_dim=128", "model.num_heads=4"], ["eval.ssl=world"]):
        check_config(compose(overrides))


def test_eval_ssl_accepts_what_evaluation_accepts(monkeypatch):
    """One tuple (mospa.config.schema.SSL_MODES, which evaluation imports) says which eval.ssl
    values exist: heard is one; a mode added there is accepted."""
    import mospa.evaluation.protocol as evaluation
    from mospa.config import schema

    assert evaluation.SSL_MODES is schema.SSL_MODES and "heard" in schema.SSL_MODES
    check_config(compose(["eval.ssl=heard"]))
    with pytest.raises(ConfigError, match="eval.ssl=later: must be one of gt, world, heard"):
        check_config(compose(["eval.ssl=later"]))
    monkeypatch.setattr(schema, "SSL_MODES", (*schema.SSL_MODES, "later"))
    check_config(compose(["eval.ssl=later"]))


def _config_combos() -> dict[str, list[list[str]]]:
    """Every group file (one test per group), and each experiment with each ablation and with
    each model (two tests per experiment): split so that two workers share them."""
    g = groups()
    combos = {group: [[f"{group}={name}"] for name in names] for group, names in g.items()}
    for exp in g["experiment"]:
        combos[f"experiment={exp}+ablation"] = [[f"experiment={exp}", f"ablation={a}"] for a in g["ablation"]]
        combos[f"experiment={exp}+model"] = [[f"experiment={exp}", f"model={m}"] for m in g["model"]]
    return combos


_COMBOS = _config_combos()


def test_the_config_combos_cover_every_group_and_experiment():
    g = groups()
    assert set(g) <= set(_COMBOS)
    assert all(len(_COMBOS[group]) == len(names) > 0 for group, names in g.items())
    for e in g["experiment"]:
        assert len(_COMBOS[f"experiment={e}+ablation"]) == len(g["ablation"]) > 0
        assert len(_COMBOS[f"experiment={e}+model"]) == len(g["model"]) > 0


@pytest.mark.parametrize("part", sorted(_COMBOS))
def test_every_repository_config_is_in_range(part):
    """Every group file, each experiment with each ablation, and each experiment with each model."""
    for overrides in _COMBOS[part]:
        try:
            check_config(compose(overrides))
        except ConfigError as e:
            pytest.fail(f"{' '.join(overrides)}: {e}")


# ---------------------------------------------------------------- mospa sample: source files
class Trap:
    """Unpickling one of these is seen (a file refused without unpickling leaves TRAPPED empty)."""

    def __setstate__(self, state):
        TRAPPED.append(state)


TRAPPED: list = []


def _write_bad(path, kind):
    if kind == "empty_rows":
        np.save(path, np.zeros((0, 3), np.float32))
    elif kind == "two_columns":
        np.save(path, np.zeros((5, 2), np.float32))
    elif kind == "nan":
        a = np.ones((5, 3), np.float32)
        a[2, 1] = np.nan
        np.save(path, a)
    elif kind == "inf":
        a = np.ones((4, 3), np.float64)
        a[0, 0] = -np.inf
        np.save(path, a)
    elif kind == "text":
        path.write_text("0,1,2\n3,4,5\n")
    elif kind == "empty_file":
        path.write_bytes(b"")
    elif kind == "objects":
        t = Trap()
        t.x = 1
        np.save(path, np.array([t, t, t], dtype=object), allow_pickle=True)
    elif kind == "strings":
        np.save(path, np.array([["a", "b", "c"]]))
    return path


BAD_FILES = [
    ("empty_rows", ("no positions", "(0, 3)"), ()),
    ("two_columns", ("(N, 3)", "(5, 2)"), ()),
    ("nan", ("non-finite",), ("shape",)),
    ("inf", ("non-finite",), ("shape",)),
    ("text", ("not a .npy array file",), ("allow_pickle", "pickled")),
    ("empty_file", ("not a .npy array file", "empty"), ()),
    ("objects", ("Python objects",), ("allow_pickle", "pickled")),
    ("strings", ("not real numbers",), ()),
]


@pytest.mark.parametrize("flag", ["--source-path", "--source-file"])
@pytest.mark.parametrize("kind, needles, absent", BAD_FILES, ids=[b[0] for b in BAD_FILES])
def test_sample_refuses_bad_source_file_before_loading(capsys, tmp_path, wavs, junk_ckpt, flag, kind, needles,
                                                       absent):
    left, right, _ = wavs
    TRAPPED.clear()
    bad = _write_bad(tmp_path / "P.npy", kind)
    out = tmp_path / "o.npz"
    line = _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--left", left, "--right", right, flag, bad,
                             "--out", out], flag, str(bad), *needles)
    for word in absent:
        assert word not in line, line
    assert "junk.ckpt" not in line  # judged before the checkpoint is read
    assert not out.exists() and TRAPPED == []


def test_sample_refuses_a_bad_clip_source_in_input_dir(capsys, tmp_path, junk_ckpt, wavs):
    import shutil

    left, right, _ = wavs
    folder = tmp_path / "clips"
    folder.mkdir()
    shutil.copy(left, folder / "a_l.wav")
    shutil.copy(right, folder / "a_r.wav")
    bad = _write_bad(folder / "a_ssl.npy", "nan")
    out = tmp_path / "out"
    _refused(capsys, ["sample", "--ckpt", junk_ckpt, "--input-dir", folder, "--out", out], "--input-dir", str(bad),
             "non-finite")
    assert not out.exists()


def test_good_source_files_pass_the_check(tmp_path):
    from mospa.generation.sample import check_positions_file, load_path

    np.save(tmp_path / "one.npy", np.array([0.0, 1.0, 2.0]))
    np.save(tmp_path / "path.npy", np.arange(12, dtype=np.int64).reshape(4, 3))
    assert check_positions_file(tmp_path / "one.npy", "--source-path").shape == (1, 3)
    assert load_path(tmp_path / "path.npy", 7, "--source-file").shape == (7, 3)


# ---------------------------------------------------------------- mospa live: --rate, --host, --port
def _live(ckpt, wavs, *flags, view=True):
    _, _, stereo = wavs
    argv = ["live", "--ckpt", ckpt, "--source-world", "1,1,1", "--fast"]
    argv += ["--stdin"] if "--rate" in flags else ["--stereo", stereo]
    return argv + ([] if view else ["--no-view"]) + list(flags)


@pytest.mark.parametrize("rate", ["1", "8", "7999", "384001", "2000000000", "-44100"])
def test_live_refuses_insane_pcm_rates(capsys, wavs, junk_ckpt, rate):
    _refused(capsys, _live(junk_ckpt, wavs, "--rate", rate, view=False), f"--rate {rate}", "8000..384000 Hz")


@pytest.mark.parametrize("rate, shown", [("2e9", "2000000000"), ("44100.5", "44100.5")])
def test_live_rate_in_float_notation_or_fractional_is_refused_in_range(capsys, wavs, junk_ckpt, rate, shown):
    _refused(capsys, _live(junk_ckpt, wavs, "--rate", rate, view=False), f"--rate {shown}", "whole number")


def _bindable(host: str) -> bool:
    s = socket.socket()
    try:
        s.bind((host, 0))
        return True
    except OSError as e:
        assert e.errno == errno.EADDRNOTAVAIL, e
        return False
    finally:
        s.close()


@pytest.mark.parametrize("host, needles", [
    ("999.1.1.1", ("not a valid IP address",)),
    ("10.255.255.1", ("cannot listen on that address (not an address of this machine)",)),
    ("192.0.2.1", ("not an address of this machine",)),
    ("no-such-host.invalid", ("not an address or a known host name",)),
])
def test_live_refuses_a_host_it_cannot_listen_on_at_once(capsys, wavs, junk_ckpt, host, needles):
    pytest.importorskip("viser")
    if host[0].isdigit() and host != "999.1.1.1" and _bindable(host):
        pytest.skip(f"{host} is an address of this machine")
    t0 = time.monotonic()
    _refused(capsys, _live(junk_ckpt, wavs, "--host", host), f"--host {host}", *needles,
             "use 127.0.0.1 (default) or 0.0.0.0")
    assert time.monotonic() - t0 < 5.0


@pytest.mark.parametrize("port", ["70000", "-1", "65536"])
def test_live_refuses_ports_out_of_range(capsys, wavs, junk_ckpt, port):
    _refused(capsys, _live(junk_ckpt, wavs, "--port", port, view=False), "--port", "0..65535")


def test_local_hosts_pass_the_check():
    from mospa.generation.live import check_host

    for host in ("127.0.0.1", "0.0.0.0", "localhost", ""):
        check_host(host)
