"""Media out of motion: videos of a clip (:mod:`mospa.media.render`) and exports to other
tools (:mod:`mospa.media.export`: BVH, SMPL-X/AMASS npz, JSON joint positions).

Both read the same inputs through :func:`load_motion_file`: a SAM-style npz (``poses``,
``trans``, optional ``sound_source``, ...), a file written by ``mospa sample``, or a 300-d
motion file (an npz with ``motion`` (T, 300) or an .npy (T, 300)).
"""

from __future__ import annotations


class MediaError(ValueError):
    """A problem with a render/export input or output; the message names the file."""


from mospa.media.render import (  # noqa: E402
    camera_limits,
    load_motion_file,
    loudness_from_audio,
    render_clip,
)
from mospa.media.export import export_bvh, export_json, export_motion, export_smplx  # noqa: E402

__all__ = [
    "MediaError",
    "camera_limits",
    "export_bvh",
    "export_json",
    "export_motion",
    "export_smplx",
    "load_motion_file",
    "loudness_from_audio",
    "render_clip",
]
