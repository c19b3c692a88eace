"""The evaluator: audio and motion encoders into one embedding space (R-precision, FID, Diversity).

- :mod:`mospa.evaluation.evaluator.encoders` -- ``AudioEncoder``, ``MotionEncoder`` (plain modules, sized
  from ``evaluator.*``) and the release's ``contrastive_loss``.
- :mod:`mospa.evaluation.evaluator.model` -- ``EvaluatorModule`` (LightningModule), the evaluator file
  (``save_evaluator``, ``load_evaluator`` -> ``Evaluator``) and ``check_compatible``.
- :mod:`mospa.evaluation.evaluator.train` -- ``train_evaluator(cfg)``, behind ``mospa train-evaluator``.
"""

from mospa.evaluation.evaluator.encoders import AudioEncoder, MotionEncoder, build_encoders, contrastive_loss, pairwise_distances
from mospa.evaluation.evaluator.model import (
    Evaluator, EvaluatorError, EvaluatorModule, check_compatible, data_meta, load_evaluator, save_evaluator,
)


def train_evaluator(cfg, datamodule=None, callbacks=None):
    """See :func:`mospa.evaluation.evaluator.train.train_evaluator`."""
    from mospa.evaluation.evaluator.train import train_evaluator as _train  # lazy: the trainer imports lightning; the package itself stays light for loading an evaluator

    return _train(cfg, datamodule=datamodule, callbacks=callbacks)


__all__ = [
    "AudioEncoder", "Evaluator", "EvaluatorError", "EvaluatorModule", "MotionEncoder", "build_encoders",
    "check_compatible", "contrastive_loss", "data_meta", "load_evaluator", "pairwise_distances", "save_evaluator",
    "train_evaluator",
]
