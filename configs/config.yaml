# Top-level defaults. Each entry picks one file from configs/<group>/.
# Choose another on the command line with group=name (e.g. data=sam, trainer=gpu,
# experiment=demo); set single keys with key=value (e.g. optim.lr=2e-4).
defaults:
  - data: synthetic
  - body: default
  - model: mospa
  - diffusion: default
  - loss: default
  - optim: default
  - trainer: cpu
  - logger: default
  - evaluator: default
  - experiment: null
  - ablation: null
