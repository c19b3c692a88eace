# Ablation row "no_mfcc": the audio features without MFCC and MFCC delta (paper: FID 9.070).
# The full list minus mfcc and mfcc_delta (per ear 1096 dims, both ears 2192).
data:
  feature_parts: [chroma_cqt, chroma_stft, onset, tempogram, beats, rms, active]
