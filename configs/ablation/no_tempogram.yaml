# Ablation row "no_tempogram": the audio features without the tempogram (paper: FID 10.786).
# The full list minus tempogram (per ear 68 dims, both ears 136).
data:
  feature_parts: [mfcc, mfcc_delta, chroma_cqt, chroma_stft, onset, beats, rms, active]
