"""Still previews of motion: a row of skeleton frames with the sound source marked.

Owns the still figure (:func:`preview_figure`, :func:`save_preview`: a few frames on 3-D axes,
each with the source as a star and the root path) and :func:`source_to_world`, the local-SSL
convention in reverse. The skeleton itself is drawn as in the videos, by
:func:`mospa.media.drawing.draw_skeleton` (re-exported here). Drawn with matplotlib (Agg), no
display needed; matplotlib is imported only when a figure is made.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from mospa.body import source_frame
from mospa.media.drawing import draw_skeleton
from mospa.utils.io import atomic_path


def source_to_world(ssl_local: np.ndarray, root_rot: np.ndarray, root_pos: np.ndarray) -> np.ndarray:
    """Inverse of the local-SSL convention: s_world = R_root s_local + p_root."""
    return source_frame.to_world(ssl_local, root_rot, root_pos)


def preview_figure(joints: np.ndarray, source_world: np.ndarray, title: str, frames: Sequence[int] | None = None):
    """A row of 3-D views of a few frames, each with the source as a star and the root path."""
    import matplotlib  # lazy: matplotlib only when a figure is made

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib, after choosing the Agg backend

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
    """:func:`preview_figure` saved as a PNG at ``path`` (atomically); returns ``path``."""
    import matplotlib.pyplot as plt  # lazy: matplotlib only when a figure is made

    fig = preview_figure(joints, source_world, title, frames)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=80)
    plt.close(fig)
    return Path(path)


__all__ = ["draw_skeleton", "preview_figure", "save_preview", "source_to_world"]
