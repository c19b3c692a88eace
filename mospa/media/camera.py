"""The camera of a video: a fixed orthographic view and the framing of a whole clip.

Owns :class:`View` (azimuth 35 deg, elevation 20 deg, Y up), which projects every 3-D point of
a clip to 2-D once, up front, with numpy; :func:`camera_limits`, the screen box that keeps every
joint of every frame, the source and the floor in the picture; and :func:`floor_grid`, the
floor's grid lines. No drawing happens here (that is :mod:`mospa.media.drawing`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mospa.media import MediaError

GRID_STEP = 0.5  # metres between floor grid lines


@dataclass(frozen=True)
class View:
    """A fixed orthographic camera looking at the scene from azimuth/elevation (degrees).

    Azimuth 0 looks from +z (the front of a body in the rest pose) toward -z; positive
    azimuths move the camera toward +x. Screen x = the camera's right, screen y = its up.
    """

    azimuth: float = 35.0
    elevation: float = 20.0

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors in world coordinates; forward points away."""
        a, e = math.radians(self.azimuth), math.radians(self.elevation)
        to_camera = np.array([math.sin(a) * math.cos(e), math.sin(e), math.cos(a) * math.cos(e)])
        forward = -to_camera
        right = np.cross(forward, (0.0, 1.0, 0.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return right, up, forward

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(..., 3) world points -> ((..., 2) screen coordinates, (..., ) depth; larger = farther)."""
        right, up, forward = self.basis()
        p = np.asarray(points, dtype=np.float64)
        m = np.stack([right, up], axis=1)  # (3, 2)
        return p @ m, p @ forward


def camera_limits(points: np.ndarray, view: View | None = None, aspect: float = 4 / 3,
                  margin: float = 0.06, min_extent: float = 1.0) -> tuple[float, float, float, float]:
    """Screen limits (x0, x1, y0, y1) that keep every point in view, with the given aspect.

    points: any (..., 3) array of world positions (every joint of every frame, the source,
    the floor grid corners); NaN rows are ignored. The box around their projections is grown
    by ``margin`` of its size on each side, to at least ``min_extent`` metres, then widened
    in one direction to width / height = ``aspect`` (the panel's pixel aspect, so metres
    are square on screen).
    """
    view = view or View()
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise MediaError("camera_limits: no finite points to frame")
    xy, _ = view.project(pts)
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre = (lo + hi) / 2
    w, h = (hi - lo) * (1 + 2 * margin)
    w, h = max(w, min_extent), max(h, min_extent)
    if w / h < aspect:
        w = h * aspect
    else:
        h = w / aspect
    return (float(centre[0] - w / 2), float(centre[0] + w / 2),
            float(centre[1] - h / 2), float(centre[1] + h / 2))


def floor_grid(points: np.ndarray, floor_y: float, step: float = GRID_STEP,
               pad: float = 0.5) -> np.ndarray:
    """Grid line segments (K, 2, 3) on the plane y = floor_y covering the points' x/z extent."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    x0, x1 = np.floor((pts[:, 0].min() - pad) / step) * step, np.ceil((pts[:, 0].max() + pad) / step) * step
    z0, z1 = np.floor((pts[:, 2].min() - pad) / step) * step, np.ceil((pts[:, 2].max() + pad) / step) * step
    segs = [((x, floor_y, z0), (x, floor_y, z1)) for x in np.arange(x0, x1 + step / 2, step)]
    segs += [((x0, floor_y, z), (x1, floor_y, z)) for z in np.arange(z0, z1 + step / 2, step)]
    return np.asarray(segs, dtype=np.float64)


__all__ = ["GRID_STEP", "View", "camera_limits", "floor_grid"]
