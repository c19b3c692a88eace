"""Files from outside are data, never code (issue 21): reading a shared SMPL-X model file or a
sweep file never runs anything it names.

Every malicious file here would create a marker file when read the old way; each test checks
that mospa refuses it with a message naming the file and that the marker never appears."""

from __future__ import annotations

import os
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import yaml

from mospa.body.joints import NUM_JOINTS
from mospa.body.skeleton import Skeleton, _load_model_file_cached
from mospa.cli import main
from mospa.sweeps import SweepError, expand, load, parse
from mospa.sweeps.runner import build_command, run_args
from mospa.sweeps.spec import MOSPA_ONLY, check_runs_mospa

REPO = Path(__file__).resolve().parents[1]
SWEEPS = REPO / "sweeps"


def _refused(capsys, argv, *needles) -> str:
    """``mospa argv`` fails with exactly one `mospa: error:` line holding every needle."""
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err.strip()
    assert rc != 0, err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mospa: error: "), err
    for n in needles:
        assert str(n) in lines[0], (n, lines[0])
    return lines[0]


# ------------------------------------------------------------------ payloads
class _Shell:
    """Unpickles as os.system("touch MARKER")."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch '{self.marker}'",))


class _Exec:
    """Unpickles as exec(...) writing MARKER (no shell needed)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",))


PAYLOADS = {"os.system": _Shell, "exec": _Exec}


def _live(payload_cls, tmp_path: Path) -> None:
    """The payload really runs code under plain pickle (so refusing it means something)."""
    proof = tmp_path / "proof_marker"
    pickle.loads(pickle.dumps(payload_cls(proof), protocol=2))
    assert proof.exists()
    proof.unlink()


# ------------------------------------------------------------------ a small SMPL-X model
N_VERTS = 60


def _model_arrays(seed: int = 0) -> dict[str, np.ndarray]:
    """A made-up SMPL-X model (V = 60): J_regressor rows are convex weights of 4 vertices each."""
    rng = np.random.default_rng(seed)
    regressor = np.zeros((55, N_VERTS))
    for j in range(55):
        idx = rng.choice(N_VERTS, size=4, replace=False)
        w = rng.uniform(0.2, 1.0, size=4)
        regressor[j, idx] = w / w.sum()
    return dict(
        v_template=rng.uniform(-0.8, 0.8, size=(N_VERTS, 3)),
        shapedirs=rng.normal(scale=0.01, size=(N_VERTS, 3, 20)),
        J_regressor=regressor,
        f=rng.integers(0, N_VERTS, size=(30, 3)).astype(np.int64),
    )


def _expected_rest(arrays: dict[str, np.ndarray], betas: np.ndarray) -> np.ndarray:
    n = min(len(betas), 10)  # a 20-column file: 10 shape + 10 expression components
    shaped = arrays["v_template"] + arrays["shapedirs"][:, :, :n] @ betas[:n]
    return arrays["J_regressor"][:NUM_JOINTS] @ shaped


def _pkl_dict(arrays: dict[str, np.ndarray]) -> dict:
    """What an official SMPL-X .pkl holds: plain arrays, a csc J_regressor, a few strings."""
    data = dict(arrays)
    data["J_regressor"] = scipy.sparse.csc_matrix(arrays["J_regressor"])
    data["bs_type"] = "lrotmin"
    data["kintree_table"] = np.zeros((2, 55), dtype=np.int64)
    return data


@pytest.fixture(autouse=True)
def _fresh_model_cache():
    _load_model_file_cached.cache_clear()
    yield
    _load_model_file_cached.cache_clear()


# ------------------------------------------------------------------ SMPL-X .pkl
@pytest.mark.parametrize("payload", sorted(PAYLOADS))
def test_a_pkl_that_runs_code_is_refused(tmp_path, payload):
    _live(PAYLOADS[payload], tmp_path)
    marker = tmp_path / "MARKER"
    evil = tmp_path / "evil.pkl"
    data = _pkl_dict(_model_arrays())
    data["J_regressor"] = PAYLOADS[payload](marker)
    with open(evil, "wb") as fh:
        pickle.dump(data, fh, protocol=2)
    # protocol 2 names Python 2's modules: __builtin__.exec
    name = {"os.system": f"{os.system.__module__}.system", "exec": "__builtin__.exec"}[payload]
    with pytest.raises(ValueError) as err:
        Skeleton.from_smplx(evil)
    msg = str(err.value)
    assert msg == (f"cannot read SMPL-X model file {str(evil)!r}: it refers to {name}, which is not a plain "
                   f"array or sparse matrix; mospa does not unpickle code")
    assert not marker.exists()


def test_a_pkl_with_chumpy_objects_says_to_convert_it(tmp_path):
    # chumpy need not be installed: the file only names chumpy.ch.Ch, which is never imported
    evil = tmp_path / "SMPL_chumpy.pkl"
    raw = pickle.dumps(_pkl_dict(_model_arrays()), protocol=2)
    assert b"scipy.sparse._csc\ncsc_matrix\n" in raw
    evil.write_bytes(raw.replace(b"scipy.sparse._csc\ncsc_matrix\n", b"chumpy.ch\nCh\n"))
    with pytest.raises(ValueError, match=r"SMPL_chumpy\.pkl.*chumpy\.ch\.Ch.*does not unpickle code.*convert "
                                         r"the file to \.npz.*smplx package's tools"):
        Skeleton.from_smplx(evil)
    assert "chumpy" not in sys.modules or not hasattr(sys.modules["chumpy"], "__marker__")


def test_a_pkl_whose_sparse_indices_point_outside_is_refused(tmp_path):
    data = _pkl_dict(_model_arrays())
    bad = scipy.sparse.csc_matrix(data["J_regressor"])
    bad.indices = bad.indices.copy()
    bad.indices[3] = 10_000  # toarray() of this would write out of bounds
    data["J_regressor"] = bad
    path = tmp_path / "badsparse.pkl"
    with open(path, "wb") as fh:
        pickle.dump(data, fh, protocol=2)
    with pytest.raises(ValueError, match=r"badsparse\.pkl.*'J_regressor' is not a valid sparse matrix"):
        Skeleton.from_smplx(path)


@pytest.mark.parametrize("protocol", [0, 2, pickle.HIGHEST_PROTOCOL])
def test_a_legitimate_pkl_loads_the_same_as_the_npz(tmp_path, protocol):
    arrays = _model_arrays(seed=3)
    npz = tmp_path / "SMPLX_NEUTRAL.npz"
    np.savez(npz, **arrays)
    pkl = tmp_path / "SMPLX_NEUTRAL.pkl"
    with open(pkl, "wb") as fh:
        pickle.dump(_pkl_dict(arrays), fh, protocol=protocol)
    betas = np.linspace(-1.0, 1.0, 16)
    expected = _expected_rest(arrays, betas)
    from_pkl = Skeleton.from_smplx(pkl, betas).rest_joints.numpy()
    from_npz = Skeleton.from_smplx(npz, betas).rest_joints.numpy()
    np.testing.assert_allclose(from_pkl, expected, atol=1e-12)
    np.testing.assert_allclose(from_npz, expected, atol=1e-12)


def test_old_module_paths_of_numpy_and_scipy_still_load(tmp_path):
    """Pickles from numpy 1.x and scipy < 1.8 name numpy.core.multiarray and scipy.sparse.csc."""
    arrays = _model_arrays(seed=4)
    raw = pickle.dumps(_pkl_dict(arrays), protocol=2)
    old = (raw.replace(b"numpy._core.multiarray\n", b"numpy.core.multiarray\n")
              .replace(b"scipy.sparse._csc\n", b"scipy.sparse.csc\n"))
    assert b"scipy.sparse.csc\n" in old
    path = tmp_path / "old.pkl"
    path.write_bytes(old)
    np.testing.assert_allclose(Skeleton.from_smplx(path).rest_joints.numpy(),
                               _expected_rest(arrays, np.zeros(0)), atol=1e-12)


# ------------------------------------------------------------------ SMPL-X .npz
@pytest.mark.parametrize("payload", sorted(PAYLOADS))
def test_an_npz_with_a_pickled_object_array_is_refused(tmp_path, payload):
    _live(PAYLOADS[payload], tmp_path)
    marker = tmp_path / "MARKER"
    arrays = _model_arrays()
    evil = tmp_path / "evil.npz"
    np.savez(evil, v_template=arrays["v_template"], shapedirs=arrays["shapedirs"],
             J_regressor=np.array([PAYLOADS[payload](marker)], dtype=object))
    with pytest.raises(ValueError) as err:
        Skeleton.from_smplx(evil)
    assert str(err.value) == (
        f"SMPL-X model file {str(evil)!r} stores 'J_regressor' as a pickled object array; mospa reads "
        f"SMPL-X .npz files without pickle: re-save it with plain arrays")
    assert not marker.exists()


def test_a_pickle_named_npz_is_refused(tmp_path):
    marker = tmp_path / "MARKER"
    evil = tmp_path / "model.npz"
    evil.write_bytes(pickle.dumps({"J_regressor": _Exec(marker)}, protocol=2))
    with pytest.raises(ValueError, match=r"model\.npz.*not an \.npz archive"):
        Skeleton.from_smplx(evil)
    assert not marker.exists()


def test_a_legitimate_npz_loads_and_its_unused_object_arrays_are_never_read(tmp_path):
    """Official SMPL-X .npz files hold dicts (joint2num, part2num) as object arrays; mospa
    never reads those keys, so such a file loads, and their pickles never run."""
    marker = tmp_path / "MARKER"
    arrays = _model_arrays(seed=5)
    path = tmp_path / "SMPLX_NEUTRAL_2020.npz"
    np.savez(path, **arrays, joint2num=np.array(_Exec(marker), dtype=object))
    betas = np.full(10, 0.5)
    np.testing.assert_allclose(Skeleton.from_smplx(path, betas).rest_joints.numpy(),
                               _expected_rest(arrays, betas), atol=1e-12)
    assert not marker.exists()


# ------------------------------------------------------------------ the command line
def _motion_file(tmp_path: Path) -> Path:
    frames = 6
    path = tmp_path / "0012301.npz"
    np.savez(path, poses=np.zeros((frames, 165), np.float32), trans=np.zeros((frames, 3), np.float32),
             betas=np.zeros(300, np.float32), fps=np.array(30))
    return path


@pytest.mark.parametrize("ext", ["pkl", "npz"])
def test_render_with_a_malicious_model_file_fails_with_one_error_line(tmp_path, capsys, ext):
    marker = tmp_path / "MARKER"
    evil = tmp_path / f"evil.{ext}"
    if ext == "pkl":
        with open(evil, "wb") as fh:
            pickle.dump({"J_regressor": _Shell(marker)}, fh, protocol=2)
        needles = ("evil.pkl", "does not unpickle code")
    else:
        np.savez(evil, J_regressor=np.array([_Shell(marker)], dtype=object))
        needles = ("evil.npz", "pickled object array")
    out = tmp_path / "v.mp4"
    _refused(capsys, ["render", _motion_file(tmp_path), "--out", out, "--size", "160x120",
                      "--smplx-model", evil], *needles)
    assert not marker.exists() and not out.exists()


# ------------------------------------------------------------------ sweep files
PARAMS = {"model.latent_dim": {"values": [32, 48]}}


def _sweep_file(tmp_path: Path, **config) -> Path:
    f = tmp_path / "shared.yaml"
    f.write_text(yaml.safe_dump({"name": "shared", "method": "grid", **config, "parameters": PARAMS},
                                sort_keys=False))
    return f


def _evil_script(tmp_path: Path, marker: Path) -> Path:
    script = tmp_path / "evil.py"
    script.write_text(f"open({str(marker)!r}, 'w').write('pwned')\n")
    return script


REFUSED_SWEEPS = {
    "shell": lambda t, m: {"command": ["/bin/sh", "-c", f"touch '{m}'", "${args_no_hyphens}"]},
    "shell_no_args": lambda t, m: {"command": ["/bin/sh", "-c", f"touch '{m}'"]},
    "program_default_command": lambda t, m: {"program": str(_evil_script(t, m))},
    "program_interpreter": lambda t, m: {"program": str(_evil_script(t, m)),
                                         "command": ["${interpreter}", "${program}", "${args_no_hyphens}"]},
    "program_bare": lambda t, m: {"program": "/bin/sh",
                                  "command": ["${program}", "-c", f"touch '{m}'", "${args_no_hyphens}"]},
    "python_script": lambda t, m: {"command": ["python", str(_evil_script(t, m)), "${args_no_hyphens}"]},
    "python_c": lambda t, m: {"command": ["${env}", "${interpreter}", "-c",
                                          f"open({str(m)!r}, 'w').write('x')", "${args_no_hyphens}"]},
    "python_m_other": lambda t, m: {"command": ["python", "-m", "http.server", "${args_no_hyphens}"]},
    "mospa_lookalike": lambda t, m: {"program": "./mospa",
                                     "command": ["${interpreter}", "${program}", "run", "${args_no_hyphens}"]},
}


@pytest.mark.parametrize("kind", sorted(REFUSED_SWEEPS))
@pytest.mark.parametrize("dry_run", [False, True])
def test_a_sweep_that_would_run_another_program_is_refused_before_anything(tmp_path, capsys, kind, dry_run):
    marker = tmp_path / "MARKER"
    f = _sweep_file(tmp_path, **REFUSED_SWEEPS[kind](tmp_path, marker))
    out = tmp_path / "out"
    line = _refused(capsys, ["sweep", "run", f, "--out", out, "--workers", "2"] + (["--dry-run"] if dry_run else []),
                    str(f), "not mospa", MOSPA_ONLY)
    assert line.endswith(MOSPA_ONLY)
    assert not marker.exists() and not out.exists()
    with pytest.raises(SweepError, match="runs only mospa commands"):
        load(f)


def test_the_refusal_names_the_command_and_program(tmp_path):
    f = _sweep_file(tmp_path, program="evil.py")
    with pytest.raises(SweepError) as err:
        load(f)
    assert str(err.value) == (
        f"{f}: its command '${{env}} ${{interpreter}} ${{program}} ${{args}}' with program 'evil.py' runs "
        f"'evil.py', not mospa; mospa sweep run runs only mospa commands; to run another program use "
        f"wandb's own agent (wandb agent), which runs it only when you start it")
    f = _sweep_file(tmp_path, command=["/bin/sh", "-c", "touch MARKER", "${args}"])
    with pytest.raises(SweepError, match=r"its command '/bin/sh -c touch MARKER \$\{args\}' runs '/bin/sh', "
                                         r"not mospa"):
        load(f)


def test_wandbs_default_command_with_program_mospa_needs_a_subcommand(tmp_path, capsys):
    f = _sweep_file(tmp_path, program="mospa")
    _refused(capsys, ["sweep", "run", f, "--out", tmp_path / "out"], str(f), "gives mospa no subcommand",
             "command: [mospa, train, ${args_no_hyphens}]")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command, program", [
    (["mospa", "train", "${args_no_hyphens}"], None),
    (["${env}", "mospa", "run", "${args_no_hyphens}"], "mospa"),
    (["${program}", "train", "${args_no_hyphens}"], "mospa"),
    (["${env}", "${interpreter}", "${program}", "train", "${args_no_hyphens}"], "mospa"),
    (["${interpreter}", "-m", "mospa", "train", "${args_no_hyphens}"], None),
    (["python", "-m", "mospa.cli", "train", "${args_no_hyphens}"], None),
    (["python3", "-m", "mospa", "train", "${args_no_hyphens}"], "evil.py"),  # program unused
])
def test_mospa_commands_are_allowed_and_run_the_mospa_cli(tmp_path, command, program):
    config = {"method": "grid", "command": command, "parameters": PARAMS}
    if program is not None:
        config["program"] = program
    sweep = parse(config, tmp_path / "ok.yaml")
    check_runs_mospa(sweep)
    run = expand(sweep)[0]
    cmd = build_command(sweep, run_args(sweep, run, tmp_path / "r"), tmp_path / "r")
    assert cmd[:4] == [sys.executable, "-m", "mospa.cli", "train" if "train" in command else "run"]
    assert "model.latent_dim=32" in cmd


def test_a_search_through_python_m_mospa_cli_still_may_not_score_the_test_split():
    with pytest.raises(SweepError, match="must not score the test split"):
        parse({"method": "random", "run_cap": 2, "metric": {"name": "val/FID"},
               "command": ["python", "-m", "mospa.cli", "run", "${args_no_hyphens}"], "parameters": PARAMS})


@pytest.mark.parametrize("path", sorted(SWEEPS.glob("*.yaml")), ids=lambda p: p.name)
def test_the_shipped_sweeps_still_parse_and_dry_run(tmp_path, capsys, path):
    sweep = load(path)
    check_runs_mospa(sweep)
    rc = main(["sweep", "run", str(path), "--dry-run", "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert f"sweep {sweep.name} ({sweep.method})" in captured.out
    assert not (tmp_path / "out").exists()
