# The real SAM dataset as released. Point data.root at the folder that holds
# audio/, motion/, splits/, audio.txt, ssl.npy, subject_ids.txt.
root: data/SAM
# Which id digit means which genre is not stated by the release: check before trusting it.
genre_map: {"0": dull, "1": neutral, "2": sensitive}
batch_size: 128
# The audio feature recipe's options (mospa.data.audio); the defaults are the release's.
features:
  window: symmetric    # scipy.signal.windows.hann as the release passes it; periodic: librosa's "hann"
  beat_pool: decimate  # every 4th frame, beats too (the release); max: no beat lost at 30 fps
