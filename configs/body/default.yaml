# Built-in skeleton (REFERENCE rest joints, mirror-averaged). Set smplx_model to a real
# SMPL-X neutral model file (.npz/.pkl) to use the real body.
smplx_model: null
