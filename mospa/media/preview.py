"""Pictures of motion: skeleton frames with the sound source marked.

Drawn with matplotlib (Agg), no display needed. Bones come from :data:`mospa.body.joints.PARENTS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from mospa.body.joints import PARENTS
from mospa.body import source_frame

_LEFT = {1, 4, 7, 10, 13, 16, 18, 20, 23}
_RIGHT = {2, 5, 8, 11, 14, 17, 19, 21, 24}


def source_to_world(ssl_local: np.ndarray, root_rot: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """Inverse of the local-SSL convention: s_world = R_root s_local + p_root."""
    return source_frame.to_world(ssl_local, root_rot, root_pos)


def _bone_colour(j: int) -> str:
    return "tab:blue" if j in _LEFT else "tab:red" if j in _RIGHT else "0.25"


def draw_skeleton(ax, joints: np.ndarray, alpha: float = 1.0, lw: float = 2.0) -> None:
    """One pose (25, 3) on a 3-D axis, plotted as (x, z, y) so that Y is up on screen."""
    for j, p in enumerate(PARENTS):
        if p < 0:
            continue
        a, b = joints[p], joints[j]
        ax.plot([a[0], b[0]], [a[2], b[2]], [a[1], b[1]], color=_bone_colour(j), alpha=alpha, lw=lw)


def preview_figure(joints: np.ndarray, source_world: np.ndarray, title: str, frames: Sequence[int] | None = None):
    """A row of 3-D views of a few frames, each with the source as a star and the root path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = len(joints)
    frames = list(frames) if frames is not None else [int(i) for i in np.linspace(0, T - 1, 5)]
    fig = plt.figure(figsize=(3.2 * len(frames), 3.6))
    pts = np.concatenate([joints.reshape(-1, 3), source_world.reshape(-1, 3)])
    lo, hi = pts.min(0), pts.max(0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1.0)
    for k, f in enumerate(frames):
        ax = fig.add_subplot(1, len(frames), k + 1, projection="3d")
        ax.plot(joints[: f + 1, 0, 0], joints[: f + 1, 0, 2], np.zeros(f + 1), color="0.6", lw=1)
        draw_skeleton(ax, joints[f])
        s = source_world[f]
        ax.scatter([s[0]], [s[2]], [s[1]], marker="*", s=180, color="gold", edgecolor="k", zorder=5)
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[2] - half, centre[2] + half)
        ax.set_zlim(0, 2 * half)
        ax.set_title(f"t = {f / 30 if T <= 300 else f / 120:.1f} s", fontsize=9)
        ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
        ax.view_init(elev=20, azim=-60)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def save_preview(path: str | Path, joints: np.ndarray, source_world: np.ndarray, title: str,
                 frames: Sequence[int] | None = None) -> Path:
    import matplotlib.pyplot as plt

    from mospa.utils.io import atomic_path

    fig = preview_figure(joints, source_world, title, frames)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)
    return Path(path)
