"""The media wing: pictures, videos, exports and the report page, made from motion.

What it owns:

- pictures: :mod:`mospa.media.drawing` (how a skeleton looks; the frames of a video),
  :mod:`mospa.media.camera` (the fixed camera and the framing of a clip) and
  :mod:`mospa.media.preview` (still previews with the source marked);
- videos: :mod:`mospa.media.render` (``mospa render``, :func:`render_clip`), with
  :mod:`mospa.media.loudness` (the ears and their loudness), :mod:`mospa.media.encoding`
  (MP4 with the clip's audio, GIF, atomic output) and :mod:`mospa.media.callback` (videos of
  validation clips during training);
- exports: :mod:`mospa.media.export` (``mospa export``: BVH, SMPL-X/AMASS npz, JSON joint
  positions);
- inputs: :mod:`mospa.media.motion_file` (:func:`load_motion_file`, which both render and
  export read through: a SAM-style npz with ``poses``, ``trans``, optional ``sound_source``, a
  file written by ``mospa sample``, or a 300-d motion, an npz with ``motion`` (T, 300) or an
  .npy (T, 300));
- the report page: :mod:`mospa.media.report` (``mospa report``).

What it may import (tests/test_layers.py): the wing sits beside the models, at the tier of
mospa.models / mospa.diffusion / the metrics, so it imports mospa.body, mospa.utils, the data
wing (mospa.data, mospa.config) and the rooms of its own tier (the evaluation metrics), never
the LightningModules, the trainer or the commands. :mod:`mospa.media.report` is the exception
that sits high, with the commands: it may also import mospa.sweeps, and nothing else in the
wing imports it.
"""

from __future__ import annotations

FPS = 30  # frames per second of every video and export this wing writes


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
    "FPS",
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
