"""Drawing the skeleton: how a body looks in every picture mospa makes, and the video frames.

The look, shared by the videos and the still previews (:mod:`mospa.media.preview`): the 25
joints as a stick figure, bones from :data:`mospa.body.joints.PARENTS`, left bones blue, right
bones red, midline grey (:func:`bone_colour`); :func:`draw_skeleton` puts one pose on a 3-D
matplotlib axis.

The frames of a video (:class:`FrameDrawer`): a floor grid with the figure's shadow, the root
path of the last 2 s as a fading trail on the floor, the sound source as a star with a ring
whose size follows the loudness, a caption and the clock; with a ground truth, two panels of
one camera. Chosen for speed: every point is projected once for the whole clip by the fixed
camera of :mod:`mospa.media.camera`; the figure is built once on a plain Agg canvas with 2-D
artists only (``LineCollection`` for bones, shadow, trail and grid; ``Line2D`` markers for
joints and the source). The static layer (grid, caption, titles) is drawn once and kept as a
bitmap; each frame restores it and draws only the moving artists (``draw_artist``,
"blitting"), then the RGBA buffer is read. ``blit=False`` redraws the whole canvas with
``fig.canvas.draw()`` every frame instead (same pixels, slower). See ``benchmarks/render.py``.

matplotlib is imported only when something is drawn.
"""

from __future__ import annotations

from typing import Any, Iterator, Sequence

import numpy as np

from mospa.body.joints import PARENTS
from mospa.media import FPS, MediaError
from mospa.media.camera import View, camera_limits, floor_grid

TRAIL_SECONDS = 2.0
_BONES = np.array([(p, j) for j, p in enumerate(PARENTS) if p >= 0], dtype=np.int64)  # (24, 2)
_LEFT = {1, 4, 7, 10, 13, 16, 18, 20, 23}
_RIGHT = {2, 5, 8, 11, 14, 17, 19, 21, 24}


def bone_colour(j: int) -> str:
    """The matplotlib colour of the bone ending in joint ``j``: left blue, right red, midline grey."""
    return "tab:blue" if j in _LEFT else "tab:red" if j in _RIGHT else "0.25"


def draw_skeleton(ax, joints: np.ndarray, alpha: float = 1.0, lw: float = 2.0) -> None:
    """One pose (25, 3) on a 3-D axis, plotted as (x, z, y) so that Y is up on screen."""
    for j, p in enumerate(PARENTS):
        if p < 0:
            continue
        a, b = joints[p], joints[j]
        ax.plot([a[0], b[0]], [a[2], b[2]], [a[1], b[1]], color=bone_colour(j), alpha=alpha, lw=lw)


def _bone_rgba() -> np.ndarray:
    from matplotlib.colors import to_rgba  # lazy: matplotlib only when a frame is drawn

    names = [bone_colour(j) for _, j in _BONES]
    return np.array([to_rgba(c) for c in names])


class FrameDrawer:
    """Builds one figure for a clip and returns each frame as (H, W, 3) uint8 (see module doc)."""

    CAPTION_PX = 28

    def __init__(self, panels: Sequence[np.ndarray], *, titles: Sequence[str] = (),
                 source_world: np.ndarray | None = None, loudness: np.ndarray | None = None,
                 caption: str = "", fps: int = FPS, size: tuple[int, int] = (640, 480),
                 view: View | None = None, blit: bool = True) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # lazy: matplotlib only when a frame is drawn
        from matplotlib.collections import LineCollection  # lazy: matplotlib, as above
        from matplotlib.figure import Figure  # lazy: matplotlib, as above
        from matplotlib.lines import Line2D  # lazy: matplotlib, as above

        self.view = view or View()
        self.fps = int(fps)
        self.frames = len(panels[0]) if len(panels) else 0
        if any(len(p) != self.frames for p in panels) or self.frames < 1:
            raise MediaError(f"FrameDrawer: every panel needs the same number (>= 1) of frames, got "
                             f"{[len(p) for p in panels]}")
        self.blit = blit
        w, h = int(size[0]), int(size[1])
        n = len(panels)
        self.width, self.height = w * n, h
        dpi = 100
        # +1e-3 px: Agg truncates the figure's float size; this keeps it at exactly W x H.
        self.fig = fig = Figure(figsize=((self.width + 1e-3) / dpi, (h + 1e-3) / dpi), dpi=dpi,
                                facecolor="white")
        self.canvas = FigureCanvasAgg(fig)
        band = self.CAPTION_PX if (caption or titles) else 0
        top = 1.0 - band / h

        everything = [np.asarray(p, np.float64).reshape(-1, 3) for p in panels]
        if source_world is not None:
            everything.append(np.asarray(source_world, np.float64).reshape(-1, 3))
        # The floor: y = 0, or lower when a joint ever goes below it.
        floor_y = min(float(min(np.min(np.asarray(p)[..., 1]) for p in panels)), 0.0)
        grid = floor_grid(np.concatenate(everything), floor_y)
        limits = camera_limits(np.concatenate(everything + [grid.reshape(-1, 3)]), self.view,
                               aspect=w / (h - band))
        self.limits = limits
        self.floor_y = floor_y

        loud = None if loudness is None else np.clip(np.asarray(loudness, np.float64), 0, 1)
        src = None
        if source_world is not None:
            s = np.asarray(source_world, np.float64)
            s = np.broadcast_to(s, (self.frames, 3)) if s.shape == (3,) else s
            src_xy, _ = self.view.project(s)
            base = s.copy()
            base[:, 1] = floor_y
            base_xy, _ = self.view.project(base)
            src = (src_xy, base_xy)
        self._loud = loud
        self._src = src

        bone_rgba = _bone_rgba()
        self._bone_rgba = bone_rgba
        self._dynamic: list = []
        self._panels = []
        trail_n = max(int(round(TRAIL_SECONDS * self.fps)), 2)
        ramp = np.linspace(0.05, 0.9, trail_n - 1)
        self._trail_rgba = np.column_stack([np.full((trail_n - 1, 3), 0.35), ramp])
        self._trail_n = trail_n
        grid_xy, _ = self.view.project(grid)
        for k, joints in enumerate(panels):
            ax = fig.add_axes((k / n, 0.0, 1.0 / n, top))
            ax.set_axis_off()
            ax.set_xlim(limits[0], limits[1])
            ax.set_ylim(limits[2], limits[3])
            ax.add_collection(LineCollection(grid_xy, colors="0.86", linewidths=0.8, zorder=0))
            if k < len(titles) and titles[k]:
                ax.text(0.02, 0.98, titles[k], transform=ax.transAxes, ha="left", va="top",
                        fontsize=10, color="0.2")
            j = np.asarray(joints, np.float64)
            xy, depth = self.view.project(j)
            shadow = j.copy()
            shadow[..., 1] = floor_y
            shadow_xy, _ = self.view.project(shadow)
            root_floor = shadow_xy[:, 0]
            art = {
                "shadow": LineCollection([], colors=(0, 0, 0, 0.12), linewidths=2.5, zorder=1),
                "trail": LineCollection([], linewidths=2.0, zorder=2),
                "bones": LineCollection([], linewidths=2.6, zorder=4, capstyle="round"),
                "dots": Line2D([], [], ls="none", marker="o", ms=2.6, color="0.15", zorder=5),
            }
            for name in ("shadow", "trail", "bones"):
                ax.add_collection(art[name])
            ax.add_line(art["dots"])
            if src is not None:
                art["stem"] = Line2D([], [], ls=(0, (2, 2)), lw=1.0, color="0.55", zorder=3)
                art["ring"] = Line2D([], [], ls="none", marker="o", mfc="none", mec="darkorange",
                                     mew=1.5, alpha=0.7, zorder=6)
                art["star"] = Line2D([], [], ls="none", marker="*", mfc="gold", mec="k", mew=0.8, zorder=7)
                for name in ("stem", "ring", "star"):
                    ax.add_line(art[name])
            self._panels.append({"xy": xy, "depth": depth, "shadow": shadow_xy, "root": root_floor, "art": art})
            self._dynamic.extend(sorted(art.values(), key=lambda a: a.get_zorder()))  # blit in z order
        if caption:
            fig.text(0.5, 1.0 - 0.5 * band / h, caption, ha="center", va="center", fontsize=11, color="0.1")
        self._clock = fig.text(0.99, 0.012, "", ha="right", va="bottom", fontsize=9, color="0.35",
                               family="monospace")
        self._dynamic.append(self._clock)
        self._background = None
        self._clock_cache: dict[str, Any] = {}
        if blit:
            for a in self._dynamic:
                a.set_animated(True)
            self.canvas.draw()
            self._background = self.canvas.copy_from_bbox(fig.bbox)

    def _update(self, t: int) -> None:
        for p in self._panels:
            art, xy = p["art"], p["xy"][t]
            bone_depth = p["depth"][t][_BONES].mean(axis=1)
            order = np.argsort(-bone_depth, kind="stable")  # far bones first, near ones on top
            art["bones"].set_segments(xy[_BONES[order]])
            art["bones"].set_color(self._bone_rgba[order])
            art["shadow"].set_segments(p["shadow"][t][_BONES])
            art["dots"].set_data(xy[:, 0], xy[:, 1])
            lo = max(0, t - self._trail_n + 1)
            path = p["root"][lo:t + 1]
            if len(path) >= 2:
                segs = np.stack([path[:-1], path[1:]], axis=1)
                art["trail"].set_segments(segs)
                art["trail"].set_color(self._trail_rgba[-len(segs):])
            else:
                art["trail"].set_segments([])
            if self._src is not None:
                s_xy, b_xy = self._src[0][t], self._src[1][t]
                level = 0.5 if self._loud is None else float(self._loud[min(t, len(self._loud) - 1)])
                art["stem"].set_data([s_xy[0], b_xy[0]], [s_xy[1], b_xy[1]])
                art["star"].set_data([s_xy[0]], [s_xy[1]])
                art["star"].set_markersize(11 + 13 * level)
                art["ring"].set_data([s_xy[0]], [s_xy[1]])
                art["ring"].set_markersize(14 + 46 * level)
                art["ring"].set_alpha(0.25 + 0.6 * level)
        self._clock.set_text(f"{t / self.fps:5.1f} s")

    def _draw_clock(self) -> None:
        # Text is the dearest artist to draw; the clock shows 0.1 s steps, so each of its
        # strings is rasterized once and then pasted from a cache (drawn first, right after the
        # background, so the pasted box never covers a moving artist).
        key = self._clock.get_text()
        region = self._clock_cache.get(key)
        if region is not None:
            self.canvas.restore_region(region)
            return
        self.fig.draw_artist(self._clock)
        box = self._clock.get_window_extent(self.canvas.get_renderer()).expanded(1.1, 1.3)
        self._clock_cache[key] = self.canvas.copy_from_bbox(box)

    def frame_rgba(self, t: int) -> np.ndarray:
        """Frame ``t`` as an (H, W, 4) uint8 view of the canvas (valid until the next frame)."""
        self._update(t)
        if self.blit:
            self.canvas.restore_region(self._background)
            self._draw_clock()
            for a in self._dynamic:
                if a is not self._clock:
                    a.axes.draw_artist(a)
        else:
            self.canvas.draw()
        buf = np.asarray(self.canvas.buffer_rgba())
        if buf.shape[:2] != (self.height, self.width):  # pragma: no cover - guarded by the size fix
            raise MediaError(f"internal: canvas is {buf.shape[1]}x{buf.shape[0]}, expected "
                             f"{self.width}x{self.height}")
        return buf

    def frame(self, t: int) -> np.ndarray:
        """Frame ``t`` as a contiguous (H, W, 3) uint8 array (a fresh copy)."""
        return np.ascontiguousarray(self.frame_rgba(t)[:, :, :3])

    def __iter__(self) -> Iterator[np.ndarray]:
        for t in range(self.frames):
            yield self.frame(t)

    def close(self) -> None:
        self.fig.clear()


__all__ = ["FrameDrawer", "TRAIL_SECONDS", "bone_colour", "draw_skeleton"]
