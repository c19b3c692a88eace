"""Generation: motion out of a trained checkpoint and a sound.

- :mod:`mospa.generation.sample` -- ``mospa sample``: one clip, the checkpoint's own config, the
  long-clip window policy, :func:`~mospa.generation.sample.load_checkpoint`;
- :mod:`mospa.generation.world` -- the closed SSL loop for a source placed in the world;
- :mod:`mospa.generation.heard` -- heard mode: the ears rendered from the generated head too;
- :mod:`mospa.generation.live` -- ``mospa live``: either loop fed as the audio arrives (a package:
  the loop in ``session``, the audio sources in ``chunks``, the browser view in ``view``, the
  command in ``command``).

May import every wing below it (data, synth, body, models, diffusion, training); nothing
below imports it. Kept free of imports so that a submodule loads only what it needs.
"""
