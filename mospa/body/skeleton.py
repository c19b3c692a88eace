"""The 25-joint skeleton and its forward kinematics (FK).

FK places joints exactly as the `smplx` package does for its first 25 joints (it ignores
pose blend shapes, which move vertices but never joints):

    p_0 = rest_0 + trans,                    G_0 = R_0
    p_j = p_parent + G_parent @ (rest_j - rest_parent)
    G_j = G_parent @ R_j

with R_j the local rotation of joint j and G_j its global rotation.
"""

from __future__ import annotations

import functools
import os
import pickle
import sys
import zipfile
from typing import Any, Sequence

import numpy as np
import torch
from torch import Tensor

from mospa.body.joints import MIDLINE_JOINTS, MIRROR, NUM_JOINTS, PARENTS, REST_JOINTS_RAW
from mospa.body.rotations import axis_angle_to_matrix, sixd_to_matrix

# smplx's rule for how many of a model file's shapedirs columns are body shape: files with
# at least 300 + 100 components (SMPL-X 2020) hold 300 shape then 100 expression
# components; smaller files (SMPL-X v1.0/1.1) hold 10 shape then 10 expression components.
_SMPLX_SHAPE_SPACE = 300
_SMPLX_EXPRESSION_SPACE = 100

_REQUIRED_KEYS = ("J_regressor", "v_template", "shapedirs")


def _shape_str(x: Any) -> str:
    return str(tuple(x.shape)) if hasattr(x, "shape") else type(x).__name__


def _as_float_tensor(x: Any, name: str) -> Tensor:
    if torch.is_tensor(x):
        return x if x.is_floating_point() else x.to(torch.get_default_dtype())
    try:
        arr = np.asarray(x)
    except Exception as exc:  # pragma: no cover - defensive
        raise TypeError(f"{name}: cannot convert {type(x).__name__} to a tensor") from exc
    t = torch.from_numpy(np.ascontiguousarray(arr))
    return t if t.is_floating_point() else t.to(torch.get_default_dtype())


def num_shape_components(num_shapedirs: int) -> int:
    """How many leading columns of an SMPL-X file's `shapedirs` are body shape (smplx's rule)."""
    if num_shapedirs >= _SMPLX_SHAPE_SPACE + _SMPLX_EXPRESSION_SPACE:
        return _SMPLX_SHAPE_SPACE
    return min(num_shapedirs, 10)


def _load_model_file(path: str | os.PathLike) -> dict[str, Any]:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"SMPL-X model file not found: {path!r}")
    # One read per file (and version of it): per-sequence skeletons reuse the arrays.
    st = os.stat(path)
    return _load_model_file_cached(os.path.abspath(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=2)
def _load_model_file_cached(path: str, _mtime_ns: int, _size: int) -> dict[str, Any]:
    # A model file is data someone shared: reading it must never run code (issue 21). .npz
    # is read without pickle; .pkl through an unpickler that builds only arrays and sparse
    # matrices.
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".npz", ".pkl"):
        raise ValueError(f"SMPL-X model file {path!r}: unknown extension {ext!r} (use .npz or .pkl)")
    try:
        data = _read_npz(path) if ext == ".npz" else _read_pkl(path)
    except _ModelFileRefused:
        raise
    except Exception as exc:  # a broken file can fail in any way; say which file
        raise ValueError(f"cannot read SMPL-X model file {path!r}: {type(exc).__name__}: {exc}") from None
    return {k: _checked_sparse(path, k, v) for k, v in data.items()}


class _ModelFileRefused(ValueError):
    """A model file mospa will not read (it would need pickle or code); the message says why."""


def _read_npz(path: str) -> dict[str, Any]:
    if not zipfile.is_zipfile(path):
        raise _ModelFileRefused(
            f"cannot read SMPL-X model file {path!r}: it is not an .npz archive (a zip of .npy arrays)"
        )
    with np.load(path, allow_pickle=False) as data:
        out = {}
        for key in _REQUIRED_KEYS:
            if key not in data.files:
                continue
            if _npz_member_has_objects(data.zip, key):
                raise _ModelFileRefused(
                    f"SMPL-X model file {path!r} stores {key!r} as a pickled object array; mospa reads "
                    f"SMPL-X .npz files without pickle: re-save it with plain arrays"
                )
            out[key] = data[key]
        return out


def _npz_member_has_objects(archive: zipfile.ZipFile, key: str) -> bool:
    """Whether an .npz member's header declares an object dtype (read without loading it)."""
    from numpy.lib import format as npy_format  # lazy: numpy's header reader, only to check an .npz member

    member = key + ".npy" if key + ".npy" in archive.namelist() else key
    with archive.open(member) as fh:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            _, _, dtype = npy_format.read_array_header_1_0(fh)
        else:
            _, _, dtype = npy_format.read_array_header_2_0(fh)
    return bool(dtype.hasobject)


def _read_pkl(path: str) -> dict[str, Any]:
    with open(path, "rb") as fh:
        data = _ModelUnpickler(fh, path).load()
    if not isinstance(data, dict):
        raise _ModelFileRefused(
            f"cannot read SMPL-X model file {path!r}: expected a dict of arrays, got a {type(data).__name__}"
        )
    return {k: data[k] for k in _REQUIRED_KEYS if k in data}


def _latin1_encode(text: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as Python 3 pickles (protocol 2) use it for bytes: latin-1 only."""
    if not isinstance(text, str) or encoding.lower().replace("_", "-") not in ("latin1", "latin-1"):
        raise pickle.UnpicklingError(f"it calls _codecs.encode with encoding {encoding!r}; pickled bytes "
                                     f"use latin1 only")
    return text.encode("latin1", errors)


def _allowed_globals() -> dict[tuple[str, str], Any]:
    """What official SMPL/SMPL-X .pkl files refer to: numpy arrays, dtypes and scalars, scipy
    sparse matrices (under the module paths old and new scipy pickle them as)."""
    try:
        from numpy._core import multiarray, numeric  # lazy: numpy's own pickled names, only for the SMPL .pkl allowlist
    except ImportError:  # numpy < 2
        from numpy.core import multiarray, numeric  # type: ignore[no-redef]  # lazy: the same on numpy < 2
    allowed: dict[tuple[str, str], Any] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
        ("_codecs", "encode"): _latin1_encode,
    }
    for mod in ("numpy.core", "numpy._core"):
        allowed[(f"{mod}.multiarray", "_reconstruct")] = multiarray._reconstruct
        allowed[(f"{mod}.multiarray", "scalar")] = multiarray.scalar
        allowed[(f"{mod}.numeric", "_frombuffer")] = numeric._frombuffer
    return allowed


_SPARSE_CLASSES = {
    ("scipy.sparse._csc", "csc_matrix"), ("scipy.sparse.csc", "csc_matrix"),
    ("scipy.sparse._csr", "csr_matrix"), ("scipy.sparse.csr", "csr_matrix"),
    ("scipy.sparse._csc", "csc_array"), ("scipy.sparse._csr", "csr_array"),
}


class _ModelUnpickler(pickle.Unpickler):
    """An unpickler that builds only plain data: any other global is refused, never imported."""

    def __init__(self, fh: Any, path: str) -> None:
        super().__init__(fh, encoding="latin1")
        self._path = path
        self._allowed = _allowed_globals()

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key in self._allowed:
            return self._allowed[key]
        if key in _SPARSE_CLASSES:
            import scipy.sparse  # lazy: scipy only for the sparse matrices of SMPL .pkl files

            cls = getattr(scipy.sparse, name)
            self._allowed[key] = cls
            return cls
        if key in (("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor")):
            return self._reconstructor
        if key in (("__builtin__", "object"), ("builtins", "object")):
            return object
        where = f"{module}.{name}"
        if module.split(".")[0] == "chumpy":
            raise _ModelFileRefused(
                f"cannot read SMPL-X model file {self._path!r}: it refers to {where}, a chumpy object, not a "
                f"plain array or sparse matrix; mospa does not unpickle code: convert the file to .npz with "
                f"plain arrays (e.g. with the smplx package's tools)"
            )
        raise _ModelFileRefused(
            f"cannot read SMPL-X model file {self._path!r}: it refers to {where}, which is not a plain array "
            f"or sparse matrix; mospa does not unpickle code"
        )

    def _reconstructor(self, cls: Any, base: Any, state: Any) -> Any:
        """``copyreg._reconstructor`` (how protocol 0/1 pickles store an instance), for the
        admitted sparse matrix classes only, built empty as pickle's BUILD then fills them."""
        import scipy.sparse  # lazy: scipy only for the sparse matrices of SMPL .pkl files

        sparse_classes = {getattr(scipy.sparse, n) for _, n in _SPARSE_CLASSES}
        if cls not in sparse_classes or base is not object or state is not None:
            raise _ModelFileRefused(
                f"cannot read SMPL-X model file {self._path!r}: it rebuilds a "
                f"{getattr(cls, '__name__', type(cls).__name__)} through copyreg, which is not how a plain "
                f"array or sparse matrix is stored; mospa does not unpickle code"
            )
        return object.__new__(cls)


def _checked_sparse(path: str, key: str, value: Any) -> Any:
    """A sparse matrix from a pickle is only its parts set as attributes: rebuild it from them
    and check every index, so densifying it cannot read or write out of bounds."""
    sparse = sys.modules.get("scipy.sparse")
    if sparse is None or not sparse.issparse(value):
        return value
    parts = vars(value)
    try:
        data, indices, indptr = (np.asarray(parts[k]) for k in ("data", "indices", "indptr"))
        shape = tuple(int(n) for n in parts.get("_shape", parts.get("shape")))
        if data.dtype.kind not in "biuf" or indices.dtype.kind not in "iu" or indptr.dtype.kind not in "iu":
            raise ValueError(f"its parts have dtypes {data.dtype}, {indices.dtype}, {indptr.dtype}")
        rebuilt = type(value)((data, indices, indptr), shape=shape)
        rebuilt.check_format(full_check=True)
    except Exception as exc:
        raise ValueError(f"cannot read SMPL-X model file {path!r}: {key!r} is not a valid sparse matrix "
                         f"({type(exc).__name__}: {exc})") from None
    return rebuilt


def _dense(x: Any) -> np.ndarray:
    if hasattr(x, "toarray"):  # scipy.sparse (SMPL-family .pkl files store J_regressor so)
        x = x.toarray()
    return np.asarray(x, dtype=np.float64)


class Skeleton:
    """Rest joint positions (25, 3) in metres plus the kinematic tree.

    The rest joints live as a float64 CPU tensor; every method moves them to the input's
    device and dtype (cached), so one Skeleton serves CPU and CUDA, float32 and float64.
    """

    def __init__(self, rest_joints: Any, parents: Sequence[int] = PARENTS) -> None:
        rest = _as_float_tensor(rest_joints, "rest_joints").detach().to("cpu", torch.float64)
        if rest.shape != (NUM_JOINTS, 3):
            raise ValueError(
                f"rest_joints: expected shape ({NUM_JOINTS}, 3), got {tuple(rest.shape)}"
            )
        parents = tuple(int(p) for p in parents)
        if len(parents) != NUM_JOINTS or parents[0] != -1 or any(
            not 0 <= p < i for i, p in enumerate(parents) if i > 0
        ):
            raise ValueError(
                f"parents: expected {NUM_JOINTS} indices, -1 first, each parent before its "
                f"child; got {parents}"
            )
        self._rest = rest.contiguous()
        self.parents: tuple[int, ...] = parents
        self._cache: dict[tuple[torch.device, torch.dtype], tuple[Tensor, Tensor]] = {}
        self._levels = _levels_of(parents)
        self._index_cache: dict[torch.device, tuple[list[tuple[int, int, Any]], Tensor, Tensor]] = {}

    # ------------------------------------------------------------------ construction
    @classmethod
    def default(cls) -> "Skeleton":
        """The REFERENCE rest joints, mirror-averaged left/right, midline joints at x = 0.

        For each left/right pair the left joint gets x = (x_l - x_r) / 2 (> 0, +x is the
        body's left) and the right joint its negative; y and z are the pair's averages.
        """
        raw = np.asarray(REST_JOINTS_RAW, dtype=np.float64)
        rest = raw.copy()
        for i, j in enumerate(MIRROR):
            if i == j:
                continue
            rest[i, 0] = 0.5 * (raw[i, 0] - raw[j, 0])
            rest[i, 1:] = 0.5 * (raw[i, 1:] + raw[j, 1:])
        rest[list(MIDLINE_JOINTS), 0] = 0.0
        return cls(rest)

    @classmethod
    def from_smplx(cls, path: str | os.PathLike, betas: Any = None) -> "Skeleton":
        """Rest joints of a real SMPL-X model file (.npz or .pkl) for the given shape.

        rest = (J_regressor @ (v_template + shapedirs[..., :n] @ betas[:n]))[:25], where n is
        min(len(betas), number of shape components of the file): 300 for SMPL-X 2020 files
        (400 shapedirs columns, the last 100 are expressions), 10 for older files (20
        columns). Extra betas are ignored, as smplx ignores them; missing ones count as 0.
        """
        data = _load_model_file(path)
        missing = [k for k in _REQUIRED_KEYS if k not in data]
        if missing:
            raise KeyError(f"SMPL-X model file {os.fspath(path)!r} lacks keys {missing}")
        v_template = _dense(data["v_template"])
        shapedirs = _dense(data["shapedirs"])
        regressor = _dense(data["J_regressor"])
        if shapedirs.ndim == 2:
            shapedirs = shapedirs[:, :, None]
        n_verts = v_template.shape[0]
        if (
            v_template.shape != (n_verts, 3)
            or shapedirs.ndim != 3
            or shapedirs.shape[:2] != (n_verts, 3)
            or regressor.ndim != 2
            or regressor.shape[1] != n_verts
            or regressor.shape[0] < NUM_JOINTS
        ):
            raise ValueError(
                f"SMPL-X model file {os.fspath(path)!r}: inconsistent shapes v_template "
                f"{v_template.shape} (expected (V, 3)), shapedirs {shapedirs.shape} (expected "
                f"(V, 3, K)), J_regressor {regressor.shape} (expected (>= {NUM_JOINTS}, V))"
            )
        shaped = v_template
        if betas is not None:
            b = (betas.detach().cpu().double().numpy() if torch.is_tensor(betas)
                 else np.asarray(betas, dtype=np.float64))
            if b.ndim == 2 and b.shape[0] == 1:
                b = b[0]
            if b.ndim != 1:
                raise ValueError(f"betas: expected shape (K,) or (1, K), got {b.shape}")
            n = min(b.shape[0], num_shape_components(shapedirs.shape[2]))
            if n > 0:
                shaped = v_template + shapedirs[:, :, :n] @ b[:n]
        rest = regressor[:NUM_JOINTS] @ shaped
        return cls(rest)

    # ------------------------------------------------------------------ tensors
    @property
    def rest_joints(self) -> Tensor:
        """(25, 3) float64 CPU tensor (a copy)."""
        return self._rest.clone()

    def to(self, device: Any = None, dtype: torch.dtype | None = None) -> "Skeleton":
        """Pre-warm the cache for `device`/`dtype`; returns self (methods move data anyway)."""
        ref = torch.empty(0, device=device, dtype=dtype or torch.float32)
        self._tensors_like(ref)
        return self

    def _tensors_like(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(rest (25, 3), offsets (25, 3)) on x's device and dtype; offsets[0] = rest[0]."""
        dtype = x.dtype if x.is_floating_point() else torch.get_default_dtype()
        key = (x.device, dtype)
        hit = self._cache.get(key)
        if hit is None:
            offsets = self._rest.clone()
            offsets[1:] -= self._rest[list(self.parents[1:])]
            hit = (self._rest.to(x.device, dtype), offsets.to(x.device, dtype))
            self._cache[key] = hit
        return hit

    def offsets_like(self, x: Tensor) -> Tensor:
        """(25, 3) bone offsets rest_j - rest_parent (offsets[0] = rest pelvis) like x."""
        return self._tensors_like(x)[1]

    def rest_like(self, x: Tensor) -> Tensor:
        """(25, 3) rest joints on x's device and dtype."""
        return self._tensors_like(x)[0]

    def __getstate__(self) -> dict[str, Any]:
        # Device copies are a cache: never pickle them (DataLoader workers, checkpoints).
        return {"_rest": self._rest, "parents": self.parents}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._cache = {}
        self._levels = _levels_of(self.parents)
        self._index_cache = {}

    def _level_indices(self, device: torch.device) -> tuple[list[tuple[int, int, Any]], Tensor, Tensor]:
        """For FK on `device`: per depth level d >= 1 its slice [a, b) of the level order and
        its joints' parents' places in level d - 1 (a `_gather_spec`); the level order (joint
        ids) and its inverse (where each joint is in it)."""
        hit = self._index_cache.get(device)
        if hit is None:
            flat = [j for js, _ in self._levels for j in js]
            levels, a = [], 1
            for js, rows in self._levels[1:]:
                levels.append((a, a + len(js), _gather_spec(rows, device)))
                a += len(js)
            order = torch.tensor(flat, device=device)
            first = torch.tensor(sorted(range(len(flat)), key=flat.__getitem__), device=device)
            hit = self._index_cache[device] = (levels, order, first)
        return hit

    # ------------------------------------------------------------------ kinematics
    def fk_matrices(
        self, rotmats: Tensor, trans: Tensor, return_global: bool = False
    ) -> Tensor | tuple[Tensor, Tensor]:
        """Local rotation matrices (..., 25, 3, 3) and trans (..., 3) -> joints (..., 25, 3).

        `trans` broadcasts against the leading dims. With return_global=True also returns the
        global rotations (..., 25, 3, 3).
        """
        if not torch.is_tensor(rotmats) or rotmats.dim() < 3 or tuple(rotmats.shape[-3:]) != (
            NUM_JOINTS, 3, 3
        ):
            raise ValueError(
                f"fk_matrices: expected rotmats of shape (..., {NUM_JOINTS}, 3, 3), "
                f"got {_shape_str(rotmats)}"
            )
        trans = self._check_trans(trans, rotmats, rotmats.shape[:-3], "fk_matrices")
        lead = torch.broadcast_shapes(rotmats.shape[:-3], trans.shape[:-1])
        rotmats = rotmats.expand(*lead, NUM_JOINTS, 3, 3)
        trans = trans.expand(*lead, 3)
        _, offsets = self._tensors_like(rotmats)

        # One depth level of the tree at a time (8 levels for 25 joints, not 24 joints one by
        # one): every parent of level d is in level d - 1. Per joint the same products:
        # pos_j = pos_parent + G_parent offset_j, G_j = G_parent R_j. Joints lead the layout
        # (J, ..., 3, 3), in level order, so a level is a slice and a parent gather copies
        # whole blocks (index_select on an inner dim was slower than the products).
        levels, order, first = self._level_indices(rotmats.device)
        rot = rotmats.movedim(-3, 0).index_select(0, order)  # (J, ..., 3, 3), level order
        off = offsets.index_select(0, order).unsqueeze(-1)  # (J, 3, 1)
        off = off.view(off.shape[0], *([1] * (rot.dim() - 3)), 3, 1)
        glob = rot[:1]
        pos = (offsets[0] + trans).unsqueeze(0)
        globs, poss = [glob], [pos]
        for d, (a, b, rows) in enumerate(levels):
            gp, pp = _gather(glob, rows), _gather(pos, rows)
            pos = pp + (gp @ off[a:b]).squeeze(-1)
            poss.append(pos)
            if return_global or d + 1 < len(levels):  # the deepest level has no children
                glob = gp @ rot[a:b]
                globs.append(glob)
        joints = torch.cat(poss, dim=0).index_select(0, first).movedim(0, -2).contiguous()
        if return_global:
            return joints, torch.cat(globs, dim=0).index_select(0, first).movedim(0, -3).contiguous()
        return joints

    def fk(self, poses: Tensor, trans: Tensor, return_global: bool = False):
        """Axis-angle poses (..., 25 or 55, 3) and trans (..., 3) -> joints (..., 25, 3).

        Only the first 25 joints of the pose are used (hands and face do not move them).
        """
        if not torch.is_tensor(poses):
            poses = _as_float_tensor(poses, "poses")
        if poses.dim() < 2 or poses.shape[-1] != 3 or poses.shape[-2] not in (NUM_JOINTS, 55):
            raise ValueError(
                f"fk: expected axis-angle poses of shape (..., {NUM_JOINTS}, 3) or (..., 55, 3), "
                f"got {_shape_str(poses)}"
            )
        rotmats = axis_angle_to_matrix(poses[..., :NUM_JOINTS, :])
        return self.fk_matrices(rotmats, trans, return_global=return_global)

    def fk_6d(self, rot6d: Tensor, trans: Tensor, return_global: bool = False):
        """6D local rotations (..., 25, 6) and trans (..., 3) -> joints (..., 25, 3)."""
        if not torch.is_tensor(rot6d) or rot6d.dim() < 2 or tuple(rot6d.shape[-2:]) != (
            NUM_JOINTS, 6
        ):
            raise ValueError(
                f"fk_6d: expected 6D rotations of shape (..., {NUM_JOINTS}, 6), "
                f"got {_shape_str(rot6d)}"
            )
        return self.fk_matrices(sixd_to_matrix(rot6d), trans, return_global=return_global)

    @staticmethod
    def _check_trans(trans: Any, ref: Tensor, lead: torch.Size, fn: str) -> Tensor:
        if not torch.is_tensor(trans):
            trans = _as_float_tensor(trans, "trans")
        if trans.dim() < 1 or trans.shape[-1] != 3:
            raise ValueError(
                f"{fn}: expected trans of shape (..., 3) with leading dims {tuple(lead)}, "
                f"got {_shape_str(trans)}"
            )
        try:
            torch.broadcast_shapes(lead, trans.shape[:-1])
        except RuntimeError:
            raise ValueError(
                f"{fn}: trans of shape {tuple(trans.shape)} does not match the rotations' "
                f"leading dims {tuple(lead)} (expected trans of shape {tuple(lead) + (3,)})"
            ) from None
        return trans.to(device=ref.device, dtype=ref.dtype)

    def __repr__(self) -> str:
        height = float(self._rest[:, 1].max() - self._rest[:, 1].min())
        return f"Skeleton(joints={NUM_JOINTS}, rest height span {height:.3f} m)"


def _gather_spec(rows: list[int], device: torch.device) -> tuple[int, int] | Tensor:
    """How `_gather` takes `rows` of dim 0: a slice (start, stop) where they are consecutive
    or one row repeated (stop = -count), else an index tensor. Slices and expands back-propagate
    as views; index_select's backward (a scatter-add) cost more than the products here."""
    if rows == list(range(rows[0], rows[0] + len(rows))):
        return rows[0], rows[0] + len(rows)
    if len(set(rows)) == 1:
        return rows[0], -len(rows)
    return torch.tensor(rows, device=device)


def _gather(x: Tensor, spec: tuple[int, int] | Tensor) -> Tensor:
    """x[rows] along dim 0, for a `_gather_spec`."""
    if torch.is_tensor(spec):
        return x.index_select(0, spec)
    a, b = spec
    if b < 0:
        return x[a:a + 1].expand(-b, *x.shape[1:])
    return x[a:b]


def _levels_of(parents: tuple[int, ...]) -> list[tuple[list[int], list[int]]]:
    """The kinematic tree by depth: [(joints at depth d, for each its parent's place among
    the joints at depth d - 1)], depth 0 = [([0], [])]; joints in index order per level."""
    depth = [0] * len(parents)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    levels: list[tuple[list[int], list[int]]] = [([0], [])]
    for d in range(1, max(depth) + 1):
        prev = levels[-1][0]
        js = [j for j in range(len(parents)) if depth[j] == d]
        levels.append((js, [prev.index(parents[j]) for j in js]))
    return levels


__all__ = ["Skeleton", "num_shape_components"]
