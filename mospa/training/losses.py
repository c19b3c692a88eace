"""Training losses of the MOSPA denoiser (REFERENCE section 6): pure functions over batches.

Motion is (..., T, 300) in the layout of `mospa.data.motion` (T >= 2). Every term is a mean
squared error over entries; "delta" is the difference of consecutive frames,
x[..., 1:, :] - x[..., :-1, :].

- data: the full 300-d vector, plus its delta.
- geo:  FK joints of the predicted 6D rotations (ROT) and predicted root position (ROOT_POS)
        against FK of the ground truth's, plus the FK joint velocity (delta).
- foot: on FOOT_JOINTS (ankles and feet, 7 8 10 11), the predicted FK velocity where the
        ground-truth FK foot speed, |p[t + 1] - p[t]| in metres per 30-fps frame, is
        <= threshold (0.01); entries elsewhere count as zero, so the mean is over all foot
        velocity entries (as the release, EDGE and MDM do), not over the contact ones.
- traj: dims ROOT_POS (0:3) plus delta.
- rot:  dims ROT (75:225) plus delta.
- root: the body's own path, dims ROOT_DIMS (root position 0:3, root rotation 75:81, root
        velocity 225:228) plus delta. Not in the release (the paper's five terms above); a
        demo-recipe option: in the 300-d mean the turn is 6 of 300 dims, and at high noise the
        many unpredictable ones drown its gradient.
- accel: the FK joints' acceleration, the second difference over frames in metres per
        30-fps frame squared, against the ground truth's (MSE). Not in the release either; a
        recipe option against jitter (issue 24: sampled limbs accelerated 9-17x as hard as
        the data's). Its entries are small (the data's mean |accel| is about 1e-3 m/frame^2),
        so its weight is large (hundreds to thousands) where it is used.

Normalised motion: if the network works on motion normalised by dataset statistics, pass
`denormalize` (e.g. `MotionStats.denormalize`, which maps tensors to tensors) to
`compute_losses`; it is applied to prediction and target before the FK-based terms (geo,
foot), which need metres and real rotations. data, traj and rot stay in the space the
network predicts in.

Sample weights: `mask` is an optional (...,) weight per sample (bool or float, the leading
dims of the motion); every term becomes sum_b w_b * sum(err_b^2) / (sum_b w_b * entries per
sample), i.e. the plain mean when all weights are equal, and 0 when all are 0.

Weights: `weights_at_epoch` is a pure function of the epoch (the paper: every term weight 1,
traj and rot 3 from epoch 5000 of 6000), and `total_loss` sums weight * term.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Iterable, Mapping, Sequence

import torch
from torch import Tensor

from mospa.body.joints import FOOT_JOINTS
from mospa.body.skeleton import Skeleton
from mospa.data.motion import MOTION_DIM, ROOT_POS, ROOT_ROT, ROT, VEL, rot6d_from_vector

#: The root's position, rotation and velocity dims of the 300-d vector (the "root" term).
ROOT_DIMS: tuple[int, ...] = tuple(range(ROOT_POS.start, ROOT_POS.stop)) + tuple(
    range(ROOT_ROT.start, ROOT_ROT.stop)) + tuple(range(VEL.start, VEL.start + 3))

LOSS_TERMS: tuple[str, ...] = ("data", "geo", "foot", "traj", "rot", "root", "accel")
FK_TERMS: tuple[str, ...] = ("geo", "foot", "accel")
FOOT_THRESHOLD = 0.01

# The paper's recipe (REFERENCE 6): total = data + geo + foot + w (traj + rot), w = 1 raised
# to 3 from epoch 5000 (of 6000).
PAPER_LOSS_WEIGHTS: dict[str, float] = {name: 1.0 for name in LOSS_TERMS if name not in ("root", "accel")}
PAPER_LOSS_SCHEDULE: list[dict[str, Any]] = [{"epoch": 5000, "weights": {"traj": 3.0, "rot": 3.0}}]

_EPS = 1e-12


# ---------------------------------------------------------------------- helpers
def _check_names(names: Iterable[str], where: str, valid: Sequence[str] = LOSS_TERMS) -> None:
    for name in names:
        if name not in valid:
            raise ValueError(
                f"{where}: unknown loss term {name!r}; valid terms: {', '.join(valid)}"
            )


def _check_motion(pred: Tensor, target: Tensor) -> None:
    for name, x in (("pred", pred), ("target", target)):
        if not torch.is_tensor(x) or x.dim() < 2 or x.shape[-1] != MOTION_DIM:
            shape = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
            raise ValueError(
                f"{name}: expected motion of shape (..., T, {MOTION_DIM}); got {shape}"
            )
    if pred.shape != target.shape:
        raise ValueError(
            f"pred and target: expected the same shape; got {tuple(pred.shape)} and "
            f"{tuple(target.shape)}"
        )
    if pred.shape[-2] < 2:
        raise ValueError(
            f"motion: expected T >= 2 frames for the delta terms; got T={pred.shape[-2]}"
        )


def _check_mask(mask: Tensor | None, pred: Tensor) -> Tensor | None:
    if mask is None:
        return None
    lead = tuple(pred.shape[:-2])
    if not torch.is_tensor(mask) or tuple(mask.shape) != lead:
        shape = tuple(mask.shape) if torch.is_tensor(mask) else type(mask).__name__
        raise ValueError(f"mask: expected one weight per sample, shape {lead}; got {shape}")
    return mask.to(device=pred.device, dtype=pred.dtype)


def delta(x: Tensor, dim: int = -2) -> Tensor:
    """Difference of consecutive frames along `dim` (frames): length T - 1."""
    return x.narrow(dim, 1, x.shape[dim] - 1) - x.narrow(dim, 0, x.shape[dim] - 1)


def weighted_mse(a: Tensor, b: Tensor | float, weight: Tensor | None = None) -> Tensor:
    """Mean of (a - b)^2 over entries; `weight` (one per sample, the leading dims of a)
    weights each sample's entries (see the module docstring)."""
    sq = (a - b).square()
    if weight is None:
        return sq.mean()
    w = weight.reshape(*weight.shape, *([1] * (sq.dim() - weight.dim())))
    per_sample = sq.numel() // max(weight.numel(), 1)
    return (sq * w).sum() / (weight.sum() * per_sample).clamp_min(_EPS)


def _mse_with_delta(a: Tensor, b: Tensor, weight: Tensor | None, frame_dim: int = -2) -> Tensor:
    return weighted_mse(a, b, weight) + weighted_mse(
        delta(a, frame_dim), delta(b, frame_dim), weight
    )


def fk_joints(motion: Tensor, skeleton: Skeleton) -> Tensor:
    """(..., T, 300) -> FK joint positions (..., T, 25, 3) from its ROT and ROOT_POS parts.

    The root position is the rest pelvis plus SMPL-X `trans`, so trans = ROOT_POS - rest[0].
    """
    trans = motion[..., ROOT_POS] - skeleton.rest_like(motion)[0]
    return skeleton.fk_6d(rot6d_from_vector(motion), trans)


# ---------------------------------------------------------------------- terms
def data_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """MSE of the full 300-d vector plus MSE of its delta."""
    _check_motion(pred, target)
    return _mse_with_delta(pred, target, _check_mask(mask, pred))


def traj_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """MSE of the root position (dims 0:3) plus MSE of its delta."""
    _check_motion(pred, target)
    return _mse_with_delta(pred[..., ROOT_POS], target[..., ROOT_POS], _check_mask(mask, pred))


def rot_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """MSE of the 6D rotations (dims 75:225) plus MSE of their delta."""
    _check_motion(pred, target)
    return _mse_with_delta(pred[..., ROT], target[..., ROT], _check_mask(mask, pred))


def geo_loss_from_joints(
    pred_joints: Tensor, target_joints: Tensor, mask: Tensor | None = None
) -> Tensor:
    """FK joints (..., T, 25, 3): MSE of positions plus MSE of their velocity (delta)."""
    return _mse_with_delta(pred_joints, target_joints, mask, frame_dim=-3)


def accel_loss_from_joints(
    pred_joints: Tensor, target_joints: Tensor, mask: Tensor | None = None
) -> Tensor:
    """FK joints (..., T, 25, 3), T >= 3: MSE of their second difference over frames
    (acceleration, metres per frame squared) against the ground truth's."""
    if pred_joints.shape[-3] < 3:
        raise ValueError(f"accel loss: needs T >= 3 frames, got {pred_joints.shape[-3]}")
    return weighted_mse(delta(delta(pred_joints, -3), -3), delta(delta(target_joints, -3), -3), mask)


def foot_contact(target_joints: Tensor, threshold: float = FOOT_THRESHOLD) -> Tensor:
    """(..., T, 25, 3) ground-truth FK joints -> (..., T - 1, len(FOOT_JOINTS)) bool contact:
    foot speed |p[t + 1] - p[t]| (metres per frame) <= threshold."""
    feet = target_joints[..., list(FOOT_JOINTS), :]
    return delta(feet, -3).norm(dim=-1) <= threshold


def foot_loss_from_joints(
    pred_joints: Tensor,
    target_joints: Tensor,
    threshold: float = FOOT_THRESHOLD,
    mask: Tensor | None = None,
) -> Tensor:
    """Mean over all foot-velocity entries of (contact * predicted foot velocity)^2."""
    contact = foot_contact(target_joints.detach(), threshold)
    vel = delta(pred_joints[..., list(FOOT_JOINTS), :], -3)
    return weighted_mse(vel * contact.unsqueeze(-1).to(vel.dtype), 0.0, mask)


def geo_loss(
    pred: Tensor,
    target: Tensor,
    skeleton: Skeleton,
    mask: Tensor | None = None,
    denormalize: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """FK(pred rotations, pred root) vs FK(target's), positions plus velocity (delta)."""
    return compute_losses(pred, target, skeleton, ("geo",), mask=mask,
                          denormalize=denormalize)["geo"]


def foot_loss(
    pred: Tensor,
    target: Tensor,
    skeleton: Skeleton,
    threshold: float = FOOT_THRESHOLD,
    mask: Tensor | None = None,
    denormalize: Callable[[Tensor], Tensor] | None = None,
) -> Tensor:
    """Predicted FK foot velocity pushed to 0 where the ground-truth foot speed <= threshold."""
    return compute_losses(pred, target, skeleton, ("foot",), foot_threshold=threshold,
                          mask=mask, denormalize=denormalize)["foot"]


# ---------------------------------------------------------------------- together
def compute_losses(
    pred: Tensor,
    target: Tensor,
    skeleton: Skeleton | None,
    terms: Sequence[str] = LOSS_TERMS,
    foot_threshold: float = FOOT_THRESHOLD,
    mask: Tensor | None = None,
    denormalize: Callable[[Tensor], Tensor] | None = None,
) -> dict[str, Tensor]:
    """The requested terms only, {name: scalar}, in `terms` order.

    FK runs once (for prediction and target) when geo and/or foot is requested;
    `skeleton` may be None when neither is. `denormalize` maps normalised motion to metres
    before FK (see the module docstring); `mask` is a per-sample weight.
    """
    terms = tuple(terms)
    _check_names(terms, "compute_losses")
    _check_motion(pred, target)
    w = _check_mask(mask, pred)
    out: dict[str, Tensor] = {}
    joints: tuple[Tensor, Tensor] | None = None
    if any(name in FK_TERMS for name in terms):
        if skeleton is None:
            raise ValueError(f"compute_losses: terms {terms} need FK; pass a Skeleton")
        p, q = (pred, target) if denormalize is None else (denormalize(pred), denormalize(target))
        joints = (fk_joints(p, skeleton), fk_joints(q, skeleton))
    for name in terms:
        if name == "data":
            out[name] = _mse_with_delta(pred, target, w)
        elif name == "traj":
            out[name] = _mse_with_delta(pred[..., ROOT_POS], target[..., ROOT_POS], w)
        elif name == "rot":
            out[name] = _mse_with_delta(pred[..., ROT], target[..., ROT], w)
        elif name == "root":
            idx = torch.tensor(ROOT_DIMS, device=pred.device)
            out[name] = _mse_with_delta(pred.index_select(-1, idx), target.index_select(-1, idx), w)
        elif name == "geo":
            out[name] = geo_loss_from_joints(joints[0], joints[1], w)
        elif name == "foot":
            out[name] = foot_loss_from_joints(joints[0], joints[1], foot_threshold, w)
        elif name == "accel":
            out[name] = accel_loss_from_joints(joints[0], joints[1], w)
    return out


# ---------------------------------------------------------------------- weights
def _entry_fields(entry: Any, i: int) -> tuple[int, Mapping[str, float]]:
    if isinstance(entry, Mapping):
        if "epoch" not in entry or "weights" not in entry:
            raise ValueError(
                f"loss schedule entry {i}: expected keys 'epoch' and 'weights'; got "
                f"{sorted(entry.keys())}"
            )
        epoch, weights = entry["epoch"], entry["weights"]
    elif hasattr(entry, "epoch") and hasattr(entry, "weights"):
        epoch, weights = entry.epoch, entry.weights
    else:
        raise ValueError(
            f"loss schedule entry {i}: expected {{epoch: int, weights: dict}}; got {entry!r}"
        )
    if isinstance(epoch, bool) or int(epoch) != epoch:
        raise ValueError(f"loss schedule entry {i}: epoch must be an integer, got {epoch!r}")
    if not isinstance(weights, Mapping):
        raise ValueError(f"loss schedule entry {i}: weights must be a dict, got {weights!r}")
    return int(epoch), weights


def _weight(value: Any, where: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: weight must be a number, got {value!r}") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"{where}: weight must be finite and >= 0, got {v}")
    return v


def weights_at_epoch(
    base: Mapping[str, float], schedule: Sequence[Any] | None, epoch: int,
    terms: Sequence[str] = LOSS_TERMS,
) -> dict[str, float]:
    """Loss weights at `epoch`, a pure function of it.

    Epochs count from 1 here, in `epoch` and in the entries alike: the release's convention
    (its loop tests ``self.epoch >= 5000`` with epoch = 0-based index + 1). A Lightning
    caller passes ``current_epoch + 1`` (see MotionDiffusionModule.loss_weights), so the
    paper's entry at 5000 is in force from 0-based epoch 4999 on.

    Start from `base`; apply every schedule entry ({epoch: int, weights: {term: w}}) whose
    epoch <= the current epoch, in epoch order (entries with equal epochs in list order), so
    later entries override earlier ones. Every entry is validated whether or not it applies.
    ``terms``: the valid names (MOSPA's by default; a baseline passes its own).
    """
    _check_names(base, "loss weights", terms)
    out = {name: _weight(v, f"loss weights[{name!r}]") for name, v in base.items()}
    entries = []
    for i, entry in enumerate(schedule or ()):
        at, weights = _entry_fields(entry, i)
        _check_names(weights, f"loss schedule entry {i} (epoch {at})", terms)
        entries.append((at, i, {k: _weight(v, f"loss schedule entry {i}[{k!r}]")
                                for k, v in weights.items()}))
    for at, _, weights in sorted(entries, key=lambda e: (e[0], e[1])):
        if at <= epoch:
            out.update(weights)
    return out


def active_terms(weights: Mapping[str, float]) -> tuple[str, ...]:
    """The terms with a nonzero weight, in `LOSS_TERMS` order (what to compute)."""
    _check_names(weights, "loss weights")
    return tuple(name for name in LOSS_TERMS if float(weights.get(name, 0.0)) != 0.0)


def total_loss(losses: Mapping[str, Tensor], weights: Mapping[str, float],
               terms: Sequence[str] = LOSS_TERMS) -> Tensor:
    """sum over computed terms of weights[name] * losses[name].

    Every computed term needs a weight; a term with a nonzero weight that was not computed
    is an error (a zero-weight one is fine: it need not be computed).
    """
    _check_names(losses, "total_loss losses", terms)
    _check_names(weights, "total_loss weights", terms)
    if not losses:
        raise ValueError("total_loss: no loss terms given")
    missing = [name for name in losses if name not in weights]
    if missing:
        raise ValueError(f"total_loss: no weight for computed terms {missing}")
    absent = [name for name, w in weights.items() if float(w) != 0.0 and name not in losses]
    if absent:
        raise ValueError(f"total_loss: terms {absent} have nonzero weights but were not computed")
    total = None
    for name, value in losses.items():
        term = float(weights[name]) * value
        total = term if total is None else total + term
    return total


__all__ = [
    "LOSS_TERMS",
    "FK_TERMS",
    "FOOT_THRESHOLD",
    "PAPER_LOSS_WEIGHTS",
    "PAPER_LOSS_SCHEDULE",
    "delta",
    "weighted_mse",
    "fk_joints",
    "data_loss",
    "geo_loss",
    "foot_loss",
    "traj_loss",
    "rot_loss",
    "geo_loss_from_joints",
    "foot_contact",
    "foot_loss_from_joints",
    "compute_losses",
    "weights_at_epoch",
    "active_terms",
    "total_loss",
]
