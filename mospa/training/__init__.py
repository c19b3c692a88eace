"""Training: what ``mospa train`` needs, bottom up.

- :mod:`mospa.training.losses` and :mod:`mospa.training.optim` -- the loss terms and the
  optimisers (AdamW, Adam, Adan), pure functions and classes beside the models;
- :mod:`mospa.training.module` -- MOSPA's LightningModule and its EMA;
- :mod:`mospa.training.registry` -- the LightningModule of every ``model.name`` (MOSPA's and the
  baselines', which extend it);
- :mod:`mospa.training.run` -- the ``mospa train`` runner (run folder, loggers, resume).

Each may import the ones above it in this list; nothing here imports generation or evaluation
(the metrics and the evaluator excepted, which sit below).
"""
