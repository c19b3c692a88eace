"""Training the evaluator (a LightningModule) and using a trained one (``Evaluator``).

What changes the objective is a pure function of ``current_epoch``, so a resumed run computes
what an uninterrupted one would:

- epochs ``< recon_epochs``: ``contrastive + recon_weight * MSE(decoder(transformer(m)), m)``,
  everything trains;
- from ``recon_epochs`` on: the contrastive loss alone; the motion encoder's input projection,
  Transformer and decoder are frozen (eval mode, gradients dropped before each optimiser step)
  and its GRU and the whole audio encoder train on. (REFERENCE: "all but the GRU is frozen";
  we read it as the motion encoder's front part, the audio encoder has nothing to reconstruct.)
  The reconstruction term stays in the graph with weight 0, so under DDP every parameter still
  gets a gradient.

The evaluator file (``evaluator.ckpt``, see :func:`save_evaluator`) holds the two encoders'
weights and a ``meta`` dict of plain values: the encoder config, the feature recipe version,
the feature parts, the audio width, the dataset fingerprint, the protocol and how it was
trained. :func:`check_compatible` refuses an evaluator whose features or data differ from the
data it is asked to judge.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Mapping

import lightning as L
import torch
import torch.nn.functional as F
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from mospa.data.audio import RECIPE_VERSION, normalize_parts, recipe_options
from mospa.evaluation.evaluator.encoders import (
    AudioEncoder,
    MotionEncoder,
    build_encoders,
    contrastive_loss,
    encoder_config,
    pairwise_distances,
)
from mospa.runs import TrainingError, restore_rng_state, save_rng_state
from mospa.utils.io import atomic_path

FORMAT = "mospa-evaluator"
FORMAT_VERSION = 1
PROTOCOLS = ("mospa", "release")
RELEASE_WARNING = (
    "evaluator.protocol=release: the evaluator is trained on train + val + test windows, as the "
    "MOSPA release does. Metrics measured with it on the test split are biased (the evaluator has "
    "seen those clips); use it only to reproduce the release's numbers, and use protocol=mospa otherwise."
)


class EvaluatorError(TrainingError):
    """An evaluator file that is unusable or does not fit the data, phrased for the user."""


def _plain(cfg: Any) -> dict:
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)


class EvaluatorModule(L.LightningModule):
    """Trains :class:`AudioEncoder` and :class:`MotionEncoder` with the release's losses.

    ``evaluator_cfg`` is the ``evaluator`` config section; ``meta`` is what the saved evaluator
    will record (see :func:`mospa.evaluation.evaluator.train.evaluator_meta`).
    """

    def __init__(self, evaluator_cfg: Mapping[str, Any] | DictConfig, audio_dim: int,
                 meta: Mapping[str, Any] | None = None):
        super().__init__()
        ev = _plain(evaluator_cfg)
        self.save_hyperparameters({"evaluator": ev, "audio_dim": int(audio_dim), "meta": dict(meta or {})})
        self.ev = ev
        self.audio_dim = int(audio_dim)
        self.audio, self.motion = build_encoders(ev, self.audio_dim)

    # ------------------------------------------------------------ the objective
    def recon_active(self, epoch: int | None = None) -> bool:
        """Whether ``epoch`` (default: the current one) has the reconstruction term."""
        epoch = self.current_epoch if epoch is None else epoch
        return epoch < int(self.ev["recon_epochs"])

    def losses(self, batch: Mapping[str, Any], epoch: int | None = None) -> dict[str, Tensor]:
        motion = batch["motion"]
        a = self.audio(batch["audio"], batch["ssl"], batch["genre"])
        h = self.motion.features(motion)
        m = self.motion.embed_features(h)
        con = contrastive_loss(a.float(), m.float(), float(self.ev["margin"]))
        rec = F.mse_loss(self.motion.decoder(h).float(), motion.float())
        w = float(self.ev["recon_weight"]) if self.recon_active(epoch) else 0.0
        out = {"loss": con + w * rec, "contrastive": con, "recon": rec}
        out.update(distance_stats(a.detach().float(), m.detach().float()))
        return out

    # ------------------------------------------------------------ Lightning hooks
    def on_train_epoch_start(self) -> None:
        self.motion.freeze_front(not self.recon_active(), requires_grad=False)

    def on_before_optimizer_step(self, optimizer) -> None:
        if self.motion.front_frozen:
            for p in self.motion.front_parameters():
                p.grad = None  # Adam skips a parameter without a gradient (no momentum step either)

    def training_step(self, batch, batch_idx):
        out = self.losses(batch)
        if not torch.isfinite(out["loss"]):
            raise FloatingPointError(
                f"non-finite evaluator loss ({out['loss'].item()}) at epoch {self.current_epoch}, global step "
                f"{self.global_step}, batch {batch_idx}; clip ids {list(batch.get('id', []))}. "
                f"contrastive={out['contrastive'].item():.4g}, recon={out['recon'].item():.4g}. "
                f"Lower evaluator.lr, set trainer.gradient_clip_val, or check these clips' data."
            )
        b = batch["motion"].shape[0]
        self.log("train/loss", out["loss"], on_step=True, on_epoch=True, prog_bar=True, batch_size=b, sync_dist=True)
        for k in ("contrastive", "recon", "d_pos", "d_neg"):
            if k in out:
                self.log(f"train/{k}", out[k], on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
        self.log("recon_active", float(self.recon_active()), on_step=False, on_epoch=True, batch_size=b, sync_dist=True)
        return out["loss"]

    def validation_step(self, batch, batch_idx):
        out = self.losses(batch)
        b = batch["motion"].shape[0]
        for k in ("loss", "contrastive", "recon", "d_pos", "d_neg", "top1"):
            if k in out:
                self.log(f"val/{k}", out[k], on_epoch=True, prog_bar=k == "loss", batch_size=b, sync_dist=True)

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=float(self.ev["lr"]))

    # Random states travel in the Lightning checkpoint, as for the diffusion model (exact resume).
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        save_rng_state(checkpoint)

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        restore_rng_state(checkpoint)

    def evaluator(self, meta: Mapping[str, Any] | None = None) -> "Evaluator":
        """The trained encoders as an :class:`Evaluator` (the same modules, not copies; moved to CPU)."""
        return Evaluator(self.audio, self.motion, dict(meta if meta is not None else self.hparams["meta"]))


def distance_stats(a: Tensor, m: Tensor) -> dict[str, Tensor]:
    """Mean matched distance d_ii, mean mismatched d_ij (i != j), in-batch top-1 retrieval."""
    d = pairwise_distances(a, m)
    b = d.shape[0]
    out = {"d_pos": d.diagonal().mean()}
    if b > 1:
        off = ~torch.eye(b, dtype=torch.bool, device=d.device)
        out["d_neg"] = d[off].mean()
        out["top1"] = (d.argmin(dim=1) == torch.arange(b, device=d.device)).float().mean()
    return out


class Evaluator:
    """A trained evaluator: clips in, 2 * gru_hidden (2048)-d embeddings out, in eval mode.

    ``encode_audio(audio (B, T, D), ssl (B, T, 3) metres, genre (B,))`` and
    ``encode_motion(motion (B, T, 300))`` take batches as the data module gives them (or as the
    sampler writes them: motion in metres, never normalised) and return float32 (B, E) tensors on
    the evaluator's device, computed ``chunk`` clips at a time without gradients.
    """

    def __init__(self, audio: AudioEncoder, motion: MotionEncoder, meta: Mapping[str, Any],
                 device: str | torch.device = "cpu", chunk: int = 256):
        self.audio = audio.eval()
        self.motion = motion.eval()
        self.meta = dict(meta)
        self.chunk = int(chunk)
        self.device = torch.device(device)
        self.to(self.device)

    @property
    def protocol(self) -> str:
        return str(self.meta.get("protocol", "unknown"))

    @property
    def embedding_dim(self) -> int:
        return self.audio.embedding_dim

    @property
    def path(self) -> str | None:
        return self.meta.get("path")

    def to(self, device: str | torch.device) -> "Evaluator":
        self.device = torch.device(device)
        self.audio.to(self.device)
        self.motion.to(self.device)
        return self

    @torch.no_grad()
    def encode_audio(self, audio: Tensor, ssl: Tensor, genre: Tensor) -> Tensor:
        audio, ssl, genre = (torch.as_tensor(x) for x in (audio, ssl, genre))
        self.audio.eval()
        outs = []
        for s in range(0, audio.shape[0], self.chunk):
            sl = slice(s, s + self.chunk)
            a = audio[sl].to(self.device, torch.float32)
            src = ssl[sl].to(self.device, torch.float32)
            outs.append(self.audio(a, src, genre[sl].to(self.device)).float())
        return torch.cat(outs) if outs else torch.zeros(0, self.embedding_dim, device=self.device)

    @torch.no_grad()
    def encode_motion(self, motion: Tensor) -> Tensor:
        motion = torch.as_tensor(motion)
        self.motion.eval()
        outs = [self.motion(motion[s : s + self.chunk].to(self.device, torch.float32)).float()
                for s in range(0, motion.shape[0], self.chunk)]
        return torch.cat(outs) if outs else torch.zeros(0, self.embedding_dim, device=self.device)

    def encode_batch(self, batch: Mapping[str, Any]) -> tuple[Tensor, Tensor]:
        """(audio embeddings, motion embeddings) of a data-module batch."""
        return self.encode_audio(batch["audio"], batch["ssl"], batch["genre"]), self.encode_motion(batch["motion"])

    def __repr__(self) -> str:
        return (f"Evaluator(protocol={self.protocol!r}, dim={self.embedding_dim}, "
                f"audio_dim={self.meta.get('audio_dim')}, fingerprint={self.meta.get('fingerprint')!r}, "
                f"path={self.path!r})")


# ---------------------------------------------------------------- the evaluator file
def save_evaluator(path: str | Path, audio: AudioEncoder, motion: MotionEncoder, meta: Mapping[str, Any]) -> Path:
    """Write the evaluator file atomically (plain types and tensors: loads with weights_only)."""

    path = Path(path)
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "meta": dict(meta),
        "audio": {k: v.detach().cpu() for k, v in audio.state_dict().items()},
        "motion": {k: v.detach().cpu() for k, v in motion.state_dict().items()},
    }
    with atomic_path(path, suffix=".tmp") as tmp:
        torch.save(payload, tmp)
    return path


def load_evaluator(path: str | Path, device: str | torch.device = "cpu") -> Evaluator:
    """The evaluator written by ``mospa train-evaluator`` at ``path``."""
    path = Path(path)
    if not path.is_file():
        raise EvaluatorError(
            f"evaluator file {path} does not exist; train one with 'mospa train-evaluator data.root=...' "
            f"(it writes <run.dir>/evaluator.ckpt) and pass that path as evaluator.path"
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise EvaluatorError(
            f"{path} is not a mospa evaluator file (cannot read it as one: {e}); train one with 'mospa train-evaluator'"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise EvaluatorError(
            f"{path} is not a mospa evaluator (no '{FORMAT}' header); a diffusion checkpoint from 'mospa train' "
            f"is not one: train an evaluator with 'mospa train-evaluator'"
        )
    if int(payload.get("format_version", 0)) > FORMAT_VERSION:
        raise EvaluatorError(
            f"{path} is evaluator format {payload['format_version']}, newer than this mospa reads ({FORMAT_VERSION}); "
            f"update mospa"
        )
    meta = dict(payload["meta"])
    meta["path"] = str(path.resolve())
    audio, motion = build_encoders(encoder_config(meta["encoder"]), int(meta["audio_dim"]))
    try:
        audio.load_state_dict(payload["audio"])
        motion.load_state_dict(payload["motion"])
    except RuntimeError as e:
        raise EvaluatorError(f"{path}: the weights do not fit the encoder config it records: {e}") from None
    if meta.get("protocol") == "release":
        warnings.warn(f"{path}: " + RELEASE_WARNING, UserWarning, stacklevel=2)
    return Evaluator(audio, motion, meta, device=device)


# ---------------------------------------------------------------- compatibility
# What an evaluator's embeddings depend on, besides its weights; compared by check_compatible.
COMPAT_KEYS = ("recipe_version", "feature_window", "beat_pool", "causal_features", "feature_parts", "audio_dim",
               "fingerprint", "fps", "canonicalize")
_WHAT = {
    "recipe_version": "audio feature recipe version",
    "feature_window": "audio feature window (data.features.window)",
    "beat_pool": "beat pooling to 30 fps (data.features.beat_pool)",
    "causal_features": "the causal feature recipe (data.features.causal)",
    "feature_parts": "audio feature parts (data.feature_parts)",
    "audio_dim": "audio feature width",
    "fingerprint": "dataset fingerprint (split membership and file sizes)",
    "fps": "motion frame rate (data.fps)",
    "canonicalize": "motion canonicalisation (data.canonicalize)",
}


def data_meta(datamodule) -> dict[str, Any]:
    """The :data:`COMPAT_KEYS` of a :class:`~mospa.data.datamodule.SAMDataModule` as it is now."""

    c = datamodule.data_cfg
    options = recipe_options(c)
    return {
        "recipe_version": RECIPE_VERSION,
        "feature_window": options["window"],
        "beat_pool": options["beat_pool"],
        "causal_features": bool(options.get("causal", False)),
        "feature_parts": list(normalize_parts(list(c.feature_parts))),
        "audio_dim": int(datamodule.audio_dim),
        "fingerprint": datamodule.fingerprint,
        "fps": int(c.fps),
        "canonicalize": bool(c.canonicalize),
        "dataset_root": str(datamodule.root),
    }


def _normalised(key: str, value: Any) -> Any:
    if key == "causal_features":  # evaluators from before the option: the default recipe
        return bool(value)
    if key == "feature_parts" and value is not None:

        try:
            return list(normalize_parts(list(value)))
        except Exception:
            return list(value)
    return value


def check_compatible(evaluator: Evaluator | Mapping[str, Any], data: Any) -> Evaluator | Mapping[str, Any]:
    """Refuse an evaluator whose features or dataset differ from ``data``'s.

    ``data`` is a SAMDataModule or a meta mapping (e.g. another evaluator's ``meta``); keys it
    lacks are not compared. Raises :class:`EvaluatorError` naming every difference and the fix;
    returns ``evaluator`` when all agree.
    """
    ev_meta = evaluator.meta if isinstance(evaluator, Evaluator) else dict(evaluator)
    want = dict(data) if isinstance(data, Mapping) else data_meta(data)
    diffs = []
    for key in COMPAT_KEYS:
        if key not in want or want[key] is None:
            continue
        have, need = _normalised(key, ev_meta.get(key)), _normalised(key, want[key])
        if have != need:
            diffs.append(f"{_WHAT[key]}: evaluator {have!r}, data {need!r}")
    if not diffs:
        return evaluator
    where = ev_meta.get("path") or "the evaluator"
    root = want.get("dataset_root")
    parts = want.get("feature_parts")
    retrain = "mospa train-evaluator" + (f" data.root={root}" if root else "") + (
        f" data.feature_parts=[{','.join(parts)}]" if parts else "")
    raise EvaluatorError(
        f"{where} does not fit this data ({'; '.join(diffs)}). Its embeddings would not be comparable. "
        f"Retrain it on this data with '{retrain}', or pass the evaluator trained on it (evaluator.path=...)"
        + (f"; it was trained on {ev_meta['dataset_root']}" if ev_meta.get("dataset_root") else "")
    )


__all__ = [
    "COMPAT_KEYS", "Evaluator", "EvaluatorError", "EvaluatorModule", "FORMAT", "PROTOCOLS", "RELEASE_WARNING",
    "check_compatible", "data_meta", "distance_stats", "load_evaluator", "save_evaluator",
]
