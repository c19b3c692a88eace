"""The baselines' own motion layouts, their min-max normaliser and EDGE's losses.

Layouts (per frame; 6D = the first two rows of each rotation matrix, mospa's convention):

- ``edge`` (EDGE, LODGE): 157 = [4 contacts | 3 root position | 25 x 6D rotations], contacts
  of joints 7, 8, 10, 11 (ankles and feet), as in EDGE's release.
- ``popdg`` (POPDG): 162 = [3 root position | 25 x 6D rotations | 9 contacts], contacts of
  joints 7, 8, 10, 11, 15, 20, 21, 22, 23 (ankles, feet, head, wrists, jaw, left eye), last.
  (The MOSPA release reports 160 dims for its POPDG; 3 + 25 x 6 + 9 = 162 is what this layout
  needs for the 25-joint skeleton, and no 160-d split of it is documented.)

Contact labels: joint j is in contact at frame t when its FK speed |p[t + 1] - p[t]| is below
``contact_speed`` (0.01 m per 30-fps frame); the last frame repeats the one before it.

Back to mospa's 300-d vector: `decode` takes the root position and the rotations through
mospa.body FK (`vector_from_rot6d`), so positions and velocities are the FK of what the model
predicted and one evaluator judges every method on the same vector. Contacts are dropped.

Normalisation: `MinMaxNormalizer` maps every channel to [-1, 1] with the train split's min and
max (EDGE fits sklearn's MinMaxScaler the same way); a constant channel gets range 1.
"""

from __future__ import annotations

from typing import Iterable

import torch
from torch import Tensor, nn

from mospa.body.joints import NUM_JOINTS
from mospa.body.skeleton import Skeleton
from mospa.data.motion import MOTION_DIM, ROOT_POS, positions_from_vector, rot6d_from_vector, vector_from_rot6d

LAYOUTS = ("edge", "popdg")
EDGE_CONTACTS: tuple[int, ...] = (7, 8, 10, 11)
POPDG_CONTACTS: tuple[int, ...] = (7, 8, 10, 11, 15, 20, 21, 22, 23)
CONTACT_SPEED = 0.01


def contact_labels(joints: Tensor, joint_ids: Iterable[int], speed: float = CONTACT_SPEED) -> Tensor:
    """(..., T, 25, 3) joint positions -> (..., T, len(joint_ids)) contacts in {0, 1}."""
    ids = list(joint_ids)
    p = joints[..., ids, :]
    if p.shape[-3] < 2:
        return torch.ones(p.shape[:-1], dtype=joints.dtype, device=joints.device)
    v = (p[..., 1:, :, :] - p[..., :-1, :, :]).norm(dim=-1)
    v = torch.cat((v, v[..., -1:, :]), dim=-2)
    return (v < speed).to(joints.dtype)


class Representation:
    """One baseline layout (see the module docstring): slices and conversions."""

    def __init__(self, layout: str, contact_speed: float = CONTACT_SPEED) -> None:
        if layout not in LAYOUTS:
            raise ValueError(f"Representation: layout must be one of {LAYOUTS}, got {layout!r}")
        self.layout = layout
        self.contact_speed = float(contact_speed)
        rot = NUM_JOINTS * 6
        if layout == "edge":
            self.contact_joints = EDGE_CONTACTS
            c = len(EDGE_CONTACTS)
            self.contacts = slice(0, c)
            self.root = slice(c, c + 3)
            self.rot = slice(c + 3, c + 3 + rot)
        else:
            self.contact_joints = POPDG_CONTACTS
            self.root = slice(0, 3)
            self.rot = slice(3, 3 + rot)
            self.contacts = slice(3 + rot, 3 + rot + len(POPDG_CONTACTS))
        self.dim = 3 + rot + len(self.contact_joints)

    @property
    def non_contact(self) -> list[int]:
        """Channel indices of root and rotations (EDGE's velocity term uses these)."""
        return list(range(self.root.start, self.root.stop)) + list(range(self.rot.start, self.rot.stop))

    def encode(self, motion: Tensor, skeleton: Skeleton | None = None) -> Tensor:
        """(..., T, 300) mospa vectors in metres -> (..., T, dim). Contacts from the vector's
        own joint positions (its FK), so no skeleton is needed; the argument is accepted for
        symmetry with `decode`."""
        if motion.shape[-1] != MOTION_DIM:
            raise ValueError(f"Representation.encode: expected (..., T, {MOTION_DIM}), got {tuple(motion.shape)}")
        joints = positions_from_vector(motion)
        contacts = contact_labels(joints, self.contact_joints, self.contact_speed)
        root = motion[..., ROOT_POS]
        rot = rot6d_from_vector(motion).reshape(*motion.shape[:-1], NUM_JOINTS * 6)
        parts = {"contacts": contacts, "root": root, "rot": rot}
        order = sorted(parts, key=lambda k: getattr(self, k).start)
        return torch.cat([parts[k] for k in order], dim=-1)

    def decode(self, x: Tensor, skeleton: Skeleton) -> Tensor:
        """(..., T, dim) -> (..., T, 300) through FK of the root position and 6D rotations."""
        self._check(x, "decode")
        rot = x[..., self.rot].reshape(*x.shape[:-1], NUM_JOINTS, 6)
        return vector_from_rot6d(rot, x[..., self.root], skeleton)

    def contact(self, x: Tensor) -> Tensor:
        return x[..., self.contacts]

    def _check(self, x: Tensor, where: str) -> None:
        if x.shape[-1] != self.dim:
            raise ValueError(
                f"Representation({self.layout}).{where}: expected (..., T, {self.dim}), got {tuple(x.shape)}"
            )

    def __repr__(self) -> str:
        return f"Representation({self.layout!r}, dim={self.dim})"


class MinMaxNormalizer(nn.Module):
    """Per-channel min-max scaling to [-1, 1]; the min and range are buffers (checkpointed)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("lo", torch.full((dim,), -1.0))
        self.register_buffer("span", torch.full((dim,), 2.0))

    @torch.no_grad()
    def fit(self, x: Tensor) -> "MinMaxNormalizer":
        flat = x.reshape(-1, x.shape[-1]).to(self.lo)
        if flat.shape[0] == 0:
            raise ValueError("MinMaxNormalizer.fit: no frames to fit on")
        lo, hi = flat.min(dim=0).values, flat.max(dim=0).values
        span = hi - lo
        self.lo.copy_(lo)
        self.span.copy_(torch.where(span > 1e-8, span, torch.ones_like(span)))
        return self

    def normalize(self, x: Tensor) -> Tensor:
        return (x - self.lo.to(x.dtype)) / self.span.to(x.dtype) * 2.0 - 1.0

    def denormalize(self, x: Tensor) -> Tensor:
        return (x + 1.0) / 2.0 * self.span.to(x.dtype) + self.lo.to(x.dtype)


EDGE_TERMS: tuple[str, ...] = ("simple", "velocity", "fk", "foot")


def edge_losses(
    pred_x0: Tensor,
    x0: Tensor,
    rep: Representation,
    normalizer: MinMaxNormalizer,
    skeleton: Skeleton,
    names: Iterable[str] = EDGE_TERMS,
    contact_threshold: float = 0.95,
    fk_root_relative: bool = False,
) -> dict[str, Tensor]:
    """EDGE's loss terms on normalised (B, T, dim) prediction and target (unweighted MSEs).

    - simple: MSE over every channel;
    - velocity: MSE of the frame differences of the non-contact channels;
    - fk: MSE of FK joint positions of the denormalised prediction and target (EDGE's release
      runs FK on normalised values, its normaliser call is commented out; mospa uses metres).
      With ``fk_root_relative`` (LODGE's local stage) the root position is subtracted first;
    - foot: MSE of the FK velocity of the contact joints, counted where the model's own
      denormalised contact prediction exceeds ``contact_threshold`` (zero elsewhere, the mean
      over all entries, as EDGE).
    """
    names = list(names)
    unknown = [n for n in names if n not in EDGE_TERMS]
    if unknown:
        raise ValueError(f"edge_losses: unknown term(s) {unknown}; valid: {EDGE_TERMS}")
    out: dict[str, Tensor] = {}
    if "simple" in names:
        out["simple"] = (pred_x0 - x0).square().mean()
    if "velocity" in names:
        idx = rep.non_contact
        dp = pred_x0[..., 1:, idx] - pred_x0[..., :-1, idx]
        dt = x0[..., 1:, idx] - x0[..., :-1, idx]
        out["velocity"] = (dp - dt).square().mean()
    if "fk" in names or "foot" in names:
        p_raw, t_raw = normalizer.denormalize(pred_x0), normalizer.denormalize(x0)
        p_vec = rep.decode(p_raw, skeleton)
        pj = positions_from_vector(p_vec)
        if "fk" in names:
            tj = positions_from_vector(rep.decode(t_raw, skeleton))
            if fk_root_relative:
                pj = pj - pj[..., :1, :]
                tj = tj - tj[..., :1, :]
            out["fk"] = (pj - tj).square().mean()
        if "foot" in names:
            feet = positions_from_vector(p_vec)[..., list(rep.contact_joints), :]
            v = feet[..., 1:, :, :] - feet[..., :-1, :, :]
            static = (rep.contact(p_raw)[..., :-1, :] > contact_threshold).to(v.dtype).unsqueeze(-1)
            out["foot"] = (v * static).square().mean()
    return out


__all__ = [
    "CONTACT_SPEED", "EDGE_CONTACTS", "EDGE_TERMS", "LAYOUTS", "MinMaxNormalizer", "POPDG_CONTACTS",
    "Representation", "contact_labels", "edge_losses",
]
