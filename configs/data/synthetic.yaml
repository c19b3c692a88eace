# The built-in synthetic SAM-like set (mospa data synth). Generated on first use.
root: null
synth:
  dir: data/synthetic
  sequences: 60
  seed: 0
# The audio feature recipe's options (mospa.data.audio); the defaults are the release's.
features:
  window: symmetric    # scipy.signal.windows.hann as the release passes it; periodic: librosa's "hann"
  beat_pool: decimate  # every 4th frame, beats too (the release); max: no beat lost at 30 fps
