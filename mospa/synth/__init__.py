"""Built-in generator of a synthetic SAM-like dataset (no downloads needed).

- :mod:`mospa.synth.sounds` -- procedural sound classes (``SOUND_CLASSES``), clip placement
  (``make_clip``) and the loudness envelope (``envelope``).
- :mod:`mospa.synth.binaural` -- renders a mono source at a (possibly moving) position in the
  listener's local frame to the left and right ear (Woodworth ITD, Brown-Duda head shadow,
  rear low-pass shelf, distance gain; optional KEMAR HRTF through ``mospa[hrtf]``).
- :mod:`mospa.synth.choreography` -- how the character reacts (``REACTION_TABLE``,
  ``GENRE_PARAMS``, ``generate_motion``): SMPL-X poses at 120 fps through ``mospa.body``.
- :mod:`mospa.synth.generate` -- the dataset in the SAM layout (``mospa data synth``).

Local frame everywhere: Y up, +x toward the listener's left, the listener faces +z.
"""
