"""The house in wings: the source-frame maths defined once, unique module names, the old import
paths still working with a warning (docs/architecture.md, CHANGELOG.md)."""

from __future__ import annotations

import importlib
import inspect
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import mospa
from mospa.body import source_frame as sf
from mospa.utils.moved import MOVED, new_name

PACKAGE = Path(mospa.__file__).resolve().parent


def _frames(n: int = 5, seed: int = 0):
    rng = np.random.default_rng(seed)
    rot = Rotation.random(n, random_state=seed).as_matrix()
    return rot, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 2.0


def test_to_body_and_to_world_are_scipys_rotation_and_each_others_inverse():
    rot, origin, source = _frames()
    ref = Rotation.from_matrix(rot).inv().apply(source - origin)  # R^T (s - p), independently
    assert np.allclose(sf.to_body(source, rot, origin), ref)
    back = sf.to_world(sf.to_body(source, rot, origin), rot, origin)
    assert np.allclose(back, source)
    t = sf.to_body(torch.from_numpy(source), torch.from_numpy(rot), torch.from_numpy(origin))
    assert torch.is_tensor(t) and np.allclose(t.numpy(), ref)
    assert np.allclose(sf.to_world(source, rot), Rotation.from_matrix(rot).apply(source))  # a direction


def test_azimuth_is_positive_to_the_left_and_mirror_swaps_sides():
    left, ahead, behind = [1.0, 0.0, 0.0], [0.0, 0.0, 2.0], [0.0, 0.0, -1.0]
    assert sf.azimuth_deg(np.array(left)) == pytest.approx(90.0)
    assert sf.azimuth_deg(np.array(ahead)) == pytest.approx(0.0)
    assert abs(sf.azimuth_deg(np.array(behind))) == pytest.approx(180.0)
    s = torch.tensor([[0.5, 0.2, 1.0]])
    assert torch.allclose(sf.azimuth_deg(sf.mirror_source(s)), -sf.azimuth_deg(s))
    with pytest.raises(ValueError, match=r"expected shape \(\.\.\., 3\)"):
        sf.mirror_source(np.zeros((2, 4)))


def test_every_former_copy_now_calls_the_one_definition():
    """The functions that rotated a source on their own before the wings give source_frame's
    numbers and call it."""
    from mospa.data.mirror import mirror_ssl
    from mospa.data.motion import world_to_local_ssl
    from mospa.evaluation.metrics.reaction import source_azimuth_deg
    from mospa.media.preview import source_to_world
    from mospa.models.bailando import source_direction_world
    from mospa.synth.binaural import direction_angles, to_local

    rot, origin, source = _frames(7, seed=3)
    local = sf.to_body(source, rot, origin)
    assert np.allclose(to_local(source, origin, rot), local)
    assert np.allclose(world_to_local_ssl(source, rot, origin), local)
    assert np.allclose(source_to_world(local, rot, origin), source)
    assert np.allclose(source_direction_world(torch.from_numpy(local)[None], torch.from_numpy(rot)[None])[0].numpy(),
                       sf.to_world(local, rot))
    assert np.allclose(direction_angles(local)[0], sf.azimuth(local))
    assert np.allclose(source_azimuth_deg(torch.from_numpy(local)).numpy(), sf.azimuth_deg(local))
    assert np.allclose(mirror_ssl(local), sf.mirror_source(local))
    for fn in (to_local, world_to_local_ssl, source_to_world, source_direction_world, direction_angles,
               source_azimuth_deg, mirror_ssl):
        assert "source_frame." in inspect.getsource(fn), fn.__qualname__


# The forms the rotation of a source into (or out of) a body frame took before it had one home.
_ROTATION_FORMS = [r'einsum\("\.\.\.ji,\.\.\.j->\.\.\.i"', r'einsum\("tij,tj->ti"', r"\(rel @ rot\)",
                   r"root_rotmat @ ssl_local", r"\(rot @ s\[\.\.\., None\]\)"]


def test_a_grep_for_the_source_rotation_finds_one_definition():
    found = [f"{p.relative_to(PACKAGE)}: {m.group(0)}" for p in sorted(PACKAGE.rglob("*.py"))
             for form in _ROTATION_FORMS for m in re.finditer(form, p.read_text())]
    assert found == ['body/source_frame.py: einsum("...ji,...j->...i"']


def test_at_most_six_top_level_modules_and_no_two_modules_share_a_name():
    top = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert len(top) <= 6, top
    names: dict[str, list[str]] = {}
    for p in PACKAGE.rglob("*.py"):
        if p.name != "__init__.py":
            names.setdefault(p.stem, []).append(str(p.relative_to(PACKAGE)))
    assert {k: v for k, v in names.items() if len(v) > 1} == {}


@pytest.mark.parametrize("old", sorted(MOVED))
def test_an_old_import_path_warns_and_gives_the_new_module(old):
    new = importlib.import_module(MOVED[old])
    sys.modules.pop(old, None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mod = importlib.import_module(old)
    assert mod is new
    assert any(issubclass(w.category, DeprecationWarning) and MOVED[old] in str(w.message) for w in caught)


def test_old_paths_below_a_moved_package_and_the_old_evaluation_module():
    assert new_name("mospa.metrics.reaction") == "mospa.evaluation.metrics.reaction"
    assert new_name("mospa.data.motion") is None
    from mospa.evaluation import protocol

    with pytest.warns(DeprecationWarning, match="mospa.evaluation.protocol.evaluate"):
        from mospa.evaluation import evaluate
    assert evaluate is protocol.evaluate
    with pytest.raises(AttributeError):
        import mospa.evaluation as ev

        ev.no_such_name  # noqa: B018


def test_the_command_line_still_imports_no_torch_for_help():
    code = "import sys, mospa.cli; sys.argv = ['mospa', '--help']\ntry:\n    mospa.cli.main()\nexcept SystemExit:\n    pass\n" \
           "print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "False"


def test_the_librosa_kernel_check_sees_a_missing_kernel(monkeypatch, tmp_path):
    from mospa.utils import librosa_cache as lc

    files = [tmp_path / f"{k}-12.py311.nbi" for k in lc.KERNELS]
    monkeypatch.setattr(lc, "librosa_cache_files", lambda: files)
    assert lc.kernels_cached()
    monkeypatch.setattr(lc, "librosa_cache_files", lambda: files[1:])
    assert not lc.kernels_cached()
    assert lc.librosa_cache_files is not None and lc.KERNELS[0] == "beat.__beat_track_dp"
