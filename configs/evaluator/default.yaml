# The release's evaluator (REFERENCE section 7), trained on train + val (protocol mospa).
# protocol=release adds the test split, as the MOSPA release does: only to reproduce its numbers.
protocol: mospa
holdout: 0.1
margin: 10.0
lr: 5.0e-5
batch_size: 64
max_epochs: 1500
recon_epochs: 1000
recon_weight: 1.0
audio_hidden: 1024
gru_hidden: 1024
gru_layers: 4
motion_latent: 512
motion_layers: 4
motion_heads: 4
motion_ff: 1024
dropout: 0.1
# Standardise audio features (train-pool mean/std, kept in the evaluator); the release: false.
normalize_audio: true
# Reconstruction decoder: linear | transformer (the release's); null = transformer for
# protocol=release, linear for protocol=mospa.
recon_decoder: null
path: null
