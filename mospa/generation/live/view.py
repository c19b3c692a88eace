"""The browser view of ``mospa live`` (viser, ``pip install 'mospa[live]'``) and where it listens.

:class:`LiveView` serves the page and owns the scene: the character's joints and bones played
at 30 fps as frames are pushed, the source as a sphere under a transform gizmo (dragging it
calls the attached session's ``set_source``: the world source moves from the next hop on), the
sphere's size and colour pulsing with the RMS level of the audio arriving now, and a readout of
the time, the last hop's compute time, the real-time factor and the source position. viser
itself is imported only when a view is made (:func:`import_viser`), so ``--no-view`` and the
rest of the package run without the extra.

:func:`check_host`: ``--host`` judged before the model loads (an address this machine can
listen on), so a wrong one is refused at once rather than by the view's server.
"""

from __future__ import annotations

import asyncio
import errno
import math
import socket
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from mospa.body.joints import PARENTS
from mospa.data.streaming import FPS
from mospa.generation.live.session import LiveSession, _fmt, _xyz
from mospa.utils.errors import SamplingError

VISER_MISSING = ("the live browser view needs viser, an optional extra: pip install 'mospa[live]' "
                 "(or run with --no-view)")


def import_viser():
    try:
        import viser  # lazy: the optional extra mospa[live], needed only when a view is made
    except ImportError:
        raise SamplingError(VISER_MISSING) from None
    return viser


class LiveView:
    """The browser view (viser): skeleton played at 30 fps, a draggable source, the level.

    ``push(joints)`` queues (n, 25, 3) frames to play; ``set_level(rms)`` the level the source
    pulses with; ``set_stats(...)`` the readout. Dragging the gizmo calls the attached
    session's ``set_source``. ``url`` is the page to open."""

    BONE = (40, 60, 90)
    JOINT = (20, 110, 220)
    QUIET = np.array([110, 110, 130], np.float64)  # the source's colour at silence ...
    LOUD = np.array([255, 120, 0], np.float64)  # ... and at full level

    def __init__(self, source_world, *, host: str = "127.0.0.1", port: int = 8080, fps: int = FPS,
                 title: str = "mospa live") -> None:
        viser = import_viser()
        try:
            self.server = viser.ViserServer(host=host, port=int(port), label=title, verbose=False)
        except OSError as e:
            raise SamplingError(f"--host {host} --port {port}: cannot serve the view there ({e})") from None
        self.host = host
        self.fps = int(fps)
        self._parents = np.asarray(PARENTS)
        self._children = np.arange(1, len(PARENTS))
        self._lock = threading.Lock()
        self._frames: deque[np.ndarray] = deque()
        self.played = 0
        self.pushed = 0
        self.level = 0.0
        self._shown_level = -1.0
        self.on_source: Callable[[np.ndarray], None] | None = None
        self.drags = 0
        src = _xyz(source_world)
        scene = self.server.scene
        scene.set_up_direction("+y")
        self.server.initial_camera.position = (src[0] * 0.3 + 2.5, 2.2, src[2] * 0.3 + 4.0)
        self.server.initial_camera.look_at = (0.0, 0.9, 0.0)
        scene.add_grid("/ground", width=10.0, height=10.0, plane="xz")
        rest = np.zeros((len(PARENTS), 3), np.float32)
        rest[:, 1] = np.linspace(0.1, 1.7, len(PARENTS))
        self.joints = scene.add_point_cloud("/character/joints", points=rest, colors=self.JOINT, point_size=0.06,
                                            point_shape="circle")
        self.bones = scene.add_line_segments("/character/bones", points=self._segments(rest), colors=self.BONE,
                                             thickness=0.025)
        self.gizmo = scene.add_transform_controls("/source", scale=0.5, position=tuple(src), disable_rotations=True)
        self.sphere = scene.add_icosphere("/source/sphere", radius=0.12, color=tuple(int(c) for c in self.QUIET))
        self.gizmo.on_update(self._dragged)
        gui = self.server.gui
        gui.add_markdown("**mospa live**: drag the sphere to move the sound source")
        self.t_text = gui.add_text("time", "0.0 s", disabled=True)
        self.hop_text = gui.add_text("hop compute", "-", disabled=True)
        self.rtf_text = gui.add_text("real-time factor", "-", disabled=True)
        self.src_text = gui.add_text("source (world)", _fmt(src), disabled=True)
        self._stop = threading.Event()
        self._player = threading.Thread(target=self._play, name="mospa-live-view", daemon=True)
        self._player.start()

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}"

    def attach(self, session: LiveSession) -> None:
        self.on_source = session.set_source

    # ------------------------------------------------------------------ updates
    def push(self, joints: np.ndarray) -> None:
        j = np.asarray(joints, np.float32).reshape(-1, len(self._parents), 3)
        with self._lock:
            self._frames.extend(j)
            self.pushed += len(j)

    def set_level(self, rms: float) -> None:
        self.level = float(rms)

    def set_stats(self, *, seconds: float, hop_ms: float, rtf: float, source) -> None:
        self.t_text.value = f"{seconds:.1f} s"
        self.hop_text.value = f"{hop_ms:.0f} ms"
        self.rtf_text.value = "-" if not math.isfinite(rtf) else f"{rtf:.2f}x"
        self.src_text.value = _fmt(source)

    def _segments(self, joints: np.ndarray) -> np.ndarray:
        return np.stack([joints[self._parents[self._children]], joints[self._children]], axis=1)

    def _dragged(self, event) -> None:
        pos = np.asarray(event.target.position, np.float64)
        self.drags += 1
        self.src_text.value = _fmt(pos)
        if self.on_source is not None:
            self.on_source(pos)

    def drag_source(self, xyz, timeout: float = 5.0) -> None:
        """Move the gizmo as a browser's drag does: the client's update message goes through
        viser's own handler, which fires the ``on_update`` callbacks (for tests and scripts)."""
        from viser import _messages  # lazy: the optional extra mospa[live] (a view exists, so it is there)

        xyz = _xyz(xyz)
        drags = self.drags
        msg = _messages.TransformControlsUpdateMessage(name=self.gizmo.name, wxyz=tuple(map(float, self.gizmo.wxyz)),
                                                       position=tuple(map(float, xyz)))
        handler = self.server.scene._handle_transform_controls_updates
        asyncio.run_coroutine_threadsafe(handler(-1, msg), self.server.get_event_loop()).result(timeout)
        deadline = time.monotonic() + timeout
        while self.drags == drags and time.monotonic() < deadline:  # the callback runs in viser's pool
            time.sleep(0.005)
        if self.drags == drags:
            raise TimeoutError("the source gizmo's on_update callback did not run")

    def _level_style(self) -> tuple[float, tuple[int, int, int]]:
        db = 20 * math.log10(max(self.level, 1e-6))
        x = min(1.0, max(0.0, (db + 60.0) / 60.0))  # -60 dBFS .. 0 dBFS
        color = (1 - x) * self.QUIET + x * self.LOUD
        return 0.6 + 1.6 * x, tuple(int(c) for c in color)

    def _play(self) -> None:
        period = 1.0 / self.fps
        nxt = time.monotonic()
        while not self._stop.is_set():
            with self._lock:
                frame = self._frames.popleft() if self._frames else None
            try:
                if frame is not None:
                    with self.server.atomic():
                        self.joints.points = frame
                        self.bones.points = self._segments(frame)
                    self.played += 1
                if abs(self.level - self._shown_level) > 1e-4:
                    self._shown_level = self.level
                    scale, color = self._level_style()
                    self.sphere.scale = scale
                    self.sphere.color = color
            except Exception:  # the server is going away
                if self._stop.is_set():
                    break
                raise
            nxt += period
            wait = nxt - time.monotonic()
            if wait < -0.5:  # fell behind (a busy machine): no burst to catch up
                nxt = time.monotonic()
            self._stop.wait(max(0.0, wait))

    @property
    def queued(self) -> int:
        with self._lock:
            return len(self._frames)

    def drain(self, timeout: float | None = None) -> None:
        """Wait until every pushed frame has been played (at most ``timeout`` s)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.played < self.pushed and (deadline is None or time.monotonic() < deadline):
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._player.join(timeout=2)
        self.server.stop()


# ---------------------------------------------------------------------- where it listens
#: Seconds a host name may take to resolve before ``--host`` is refused.
HOST_RESOLVE_S = 1.0

_HOST_HINT = "use 127.0.0.1 (default) or 0.0.0.0"


def _resolve(host: str, timeout: float = HOST_RESOLVE_S) -> list[tuple]:
    """``getaddrinfo`` of ``host`` for a passive TCP socket; a numeric address at once, a name
    within ``timeout`` seconds (a daemon thread: a hung resolver does not hold the command)."""
    flags = socket.AI_PASSIVE
    try:
        return socket.getaddrinfo(host, None, 0, socket.SOCK_STREAM, 0, flags | socket.AI_NUMERICHOST)
    except (socket.gaierror, UnicodeError):
        pass
    if not host or all(c.isdigit() or c in ".:" for c in host):  # a number that is no address: 999.1.1.1
        raise SamplingError(f"--host {host}: not a valid IP address; {_HOST_HINT}")
    box: dict = {}

    def run() -> None:
        try:
            box["infos"] = socket.getaddrinfo(host, None, 0, socket.SOCK_STREAM, 0, flags)
        except (OSError, UnicodeError) as e:
            box["error"] = e

    worker = threading.Thread(target=run, daemon=True, name="mospa-live-resolve")
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise SamplingError(f"--host {host}: the name did not resolve within {timeout:g} s; {_HOST_HINT}")
    if "error" in box or not box.get("infos"):
        raise SamplingError(f"--host {host}: not an address or a known host name; {_HOST_HINT}")
    return box["infos"]


def check_host(host: str) -> None:
    """``--host``: an address this machine can listen on, judged at once (a bind to port 0 on a
    throwaway socket, closed again; nothing is sent), so a wrong address is refused before the
    model loads rather than by the view, which would retry port after port."""
    if host == "":  # every interface, as 0.0.0.0
        return
    problem = None
    for family, kind, proto, _, addr in _resolve(host):
        sock = None
        try:
            sock = socket.socket(family, kind, proto)
            sock.bind((addr[0], 0) + tuple(addr[2:]))
            return
        except OSError as e:
            if e.errno == errno.EADDRNOTAVAIL:
                problem = problem or "not an address of this machine"
            else:
                problem = problem or (e.strerror or str(e))
        finally:
            if sock is not None:
                sock.close()
    raise SamplingError(f"--host {host}: cannot listen on that address ({problem or 'no address'}): {_HOST_HINT}")

