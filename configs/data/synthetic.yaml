# The built-in synthetic SAM-like set (mospa data synth). Generated on first use.
root: null
synth:
  dir: data/synthetic
  sequences: 60
  seed: 0
