# A tiny evaluator that trains in a minute on CPU (built-in synthetic data or a test folder).
# Its embeddings are 128-d; numbers measured with it are only comparable to each other.
protocol: mospa
holdout: 0.1
margin: 10.0
lr: 1.0e-3
batch_size: 16
max_epochs: 30
recon_epochs: 10
recon_weight: 1.0
audio_hidden: 64
gru_hidden: 64
gru_layers: 1
motion_latent: 64
motion_layers: 1
motion_heads: 2
motion_ff: 128
dropout: 0.1
# Standardise audio features (train-pool mean/std, kept in the evaluator); the release: false.
normalize_audio: true
# Reconstruction decoder: linear | transformer (the release's); null = transformer for
# protocol=release, linear for protocol=mospa.
recon_decoder: null
path: null
