"""Training: the LightningModule, its EMA, and the `mospa train` runner."""
