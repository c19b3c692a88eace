# Ablation row "demo_no_mfcc" (sweeps/ablation_demo.yaml): experiment=demo's feature list without
# mfcc and mfcc_delta ("no_mfcc" is the paper's full list without them).
data:
  feature_parts: [chroma_stft, onset, beats, rms, active]
