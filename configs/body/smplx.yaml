# A real SMPL-X model file; download it yourself (licensed) and point here.
smplx_model: models/smplx/SMPLX_NEUTRAL.npz
per_sequence_betas: true
