"""The typed configuration schema: one dataclass per config group.

This is the single source of truth for every key a command accepts. YAML files under
``configs/`` only choose values; a key that is not declared here is rejected at start-up
(see :mod:`mospa.config.compose`), and a value of the wrong type names the key and the type
it expects.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from mospa.data.audio import FEATURE_PARTS

GENRES = ("dull", "neutral", "sensitive")


@dataclass
class SynthConfig:
    """The built-in synthetic SAM-like set, used whenever ``data.root`` is not given."""

    dir: str = "data/synthetic"
    sequences: int = 60
    seed: int = 0
    workers: int = 2


@dataclass
class DataConfig:
    # A folder in the released SAM layout; null means the built-in synthetic set (data.synth).
    root: Optional[str] = None
    # Feature cache; null means <root>/cache.
    cache_dir: Optional[str] = None
    feature_parts: List[str] = field(default_factory=lambda: list(FEATURE_PARTS))
    # Last digit of a SAM id -> genre name. The release never says which digit is which.
    genre_map: Dict[str, str] = field(default_factory=lambda: {"0": "dull", "1": "neutral", "2": "sensitive"})
    src_fps: int = 120
    fps: int = 30
    window: int = 240
    stride: int = 120
    # Global batch size: each device gets batch_size / world_size.
    batch_size: int = 32
    num_workers: int = 0
    # Normalise motion with train-split mean/std (stored beside the cache).
    normalize_motion: bool = False
    # Rotate/translate each sequence to face +z and start at the origin before use.
    canonicalize: bool = False
    # Worker processes for feature extraction in prepare_data.
    extract_workers: int = 2
    # Files listing ids to leave out (SAM ships ignore_list.txt).
    ignore_list: Optional[str] = "ignore_list.txt"
    synth: SynthConfig = field(default_factory=SynthConfig)


@dataclass
class BodyConfig:
    # Path to a real SMPL-X model file (.npz or .pkl). Null: the built-in default skeleton.
    smplx_model: Optional[str] = None
    # With a model file, build each sequence's skeleton from its own betas.
    per_sequence_betas: bool = True


@dataclass
class ModelConfig:
    """The denoiser. ``name`` picks the architecture; the rest are its sizes and switches."""

    name: str = "mospa"
    latent_dim: int = 512
    num_layers: int = 4
    num_heads: int = 8
    ff_dim: int = 1024
    dropout: float = 0.2
    activation: str = "gelu"
    # False = post-norm, as in the release.
    norm_first: bool = False
    audio_hidden: int = 1024
    use_genre: bool = True
    use_ssl: bool = True
    # per_frame (unit vector each frame), none (metres), release_time (the release's defect).
    ssl_norm: str = "per_frame"


@dataclass
class DiffusionConfig:
    steps: int = 1000
    schedule: str = "cosine"
    predict: str = "x0"
    # Sampling: step count (respaced from ``steps``), sampler and guidance.
    sample_steps: int = 1000
    sampler: str = "ddpm"
    ddim_eta: float = 0.0
    # Classifier-free guidance scale at sampling; 1.0 = off.
    guidance: float = 1.0
    # Clamp predicted x0 to [-clip, clip] while sampling; null = no clipping (the release).
    clip: Optional[float] = None
    # Per-condition dropout probability in training (the release drops audio only, p = 0.1).
    cond_drop: Dict[str, float] = field(default_factory=lambda: {"audio": 0.1, "ssl": 0.0, "genre": 0.0})


@dataclass
class LossScheduleEntry:
    epoch: int = 0
    weights: Dict[str, float] = field(default_factory=dict)


@dataclass
class LossConfig:
    # Terms computed at all; a term not listed is off whatever its weight.
    terms: List[str] = field(default_factory=lambda: ["data", "geo", "foot", "traj", "rot"])
    weights: Dict[str, float] = field(
        default_factory=lambda: {"data": 1.0, "geo": 1.0, "foot": 1.0, "traj": 1.0, "rot": 1.0}
    )
    # From each entry's epoch on, its weights replace the base ones (pure function of the epoch).
    schedule: List[LossScheduleEntry] = field(default_factory=list)
    # Ground-truth foot speed (metres per 30-fps frame) under which a foot counts as planted.
    foot_threshold: float = 0.01


@dataclass
class OptimConfig:
    lr: float = 1e-4
    weight_decay: float = 0.0
    betas: List[float] = field(default_factory=lambda: [0.9, 0.999])
    # Cosine annealing from lr to lr_min over the run (trainer.max_epochs).
    lr_min: float = 1e-5
    ema_decay: float = 0.995
    # Use the EMA weights for validation and sampling.
    use_ema: bool = True


@dataclass
class TrainConfig:
    # Resume: null (fresh), "last" (run.dir/checkpoints/last.ckpt) or a checkpoint path.
    resume: Optional[str] = None
    # Every N epochs: sample a few validation clips and log their reconstruction error.
    sample_every_n_epochs: int = 50
    sample_clips: int = 4
    # Checkpoint selection (never the test split).
    monitor: str = "val/loss"
    monitor_mode: str = "min"
    # Optional evaluator checkpoint: when set, the clips sampled every sample_every_n_epochs
    # also give val/FID and val/R@1 (with the same metric classes as mospa eval).
    evaluator: Optional[str] = None
    save_every_n_epochs: int = 1


@dataclass
class TrainerConfig:
    """Passed to ``lightning.Trainer`` as they are."""

    accelerator: str = "auto"
    devices: Any = "auto"
    num_nodes: int = 1
    strategy: Any = "auto"
    precision: Any = "32-true"
    max_epochs: Optional[int] = 6000
    max_steps: int = -1
    accumulate_grad_batches: int = 1
    gradient_clip_val: Optional[float] = None
    deterministic: Any = False
    benchmark: Optional[bool] = None
    check_val_every_n_epoch: Optional[int] = 1
    val_check_interval: Optional[Any] = None
    log_every_n_steps: int = 10
    limit_train_batches: Optional[Any] = None
    limit_val_batches: Optional[Any] = None
    num_sanity_val_steps: int = 0
    enable_progress_bar: bool = True


@dataclass
class WandbConfig:
    enabled: bool = True
    # offline (default: nothing leaves the machine; upload later with wandb sync), online, disabled.
    mode: str = "offline"
    project: str = "mospa"
    entity: Optional[str] = None
    group: Optional[str] = None
    tags: List[str] = field(default_factory=list)
    name: Optional[str] = None


@dataclass
class CSVLoggerConfig:
    enabled: bool = True


@dataclass
class LoggerConfig:
    wandb: WandbConfig = field(default_factory=WandbConfig)
    csv: CSVLoggerConfig = field(default_factory=CSVLoggerConfig)


@dataclass
class RunConfig:
    # Output folder of this command; null makes runs/<command>-<timestamp>.
    dir: Optional[str] = None
    seed: int = 1024
    name: Optional[str] = None


@dataclass
class EvaluatorConfig:
    """The audio/motion embedding network behind R-precision, FID and Diversity
    (``mospa train-evaluator``; see :mod:`mospa.evaluator`)."""

    # mospa: trained on train + val windows. release: train + val + test, the release's defect,
    # kept only to reproduce its numbers (recorded in the checkpoint, warned about).
    protocol: str = "mospa"
    # Fraction of the training pool's sequences (whole sequences, seeded by run.seed) held out
    # to monitor val/loss; 0 = no validation. Held-out sequences are not trained on.
    holdout: float = 0.1
    margin: float = 10.0
    lr: float = 5e-5
    # Global batch: each device gets batch_size / world size.
    batch_size: int = 64
    # Overrides trainer.max_epochs for this command.
    max_epochs: int = 1500
    # Epochs with the motion reconstruction term; afterwards the motion encoder's input
    # projection, Transformer and decoder are frozen (its GRU and the audio encoder train on).
    recon_epochs: int = 1000
    recon_weight: float = 1.0
    # Audio GRU input width: Linear(D -> audio_hidden - 4), then unit SSL (3) and genre (1).
    audio_hidden: int = 1024
    # Both bi-GRUs: hidden size and layers; the embedding is 2 * gru_hidden wide.
    gru_hidden: int = 1024
    gru_layers: int = 4
    motion_latent: int = 512
    motion_layers: int = 4
    motion_heads: int = 4
    motion_ff: int = 1024
    dropout: float = 0.1
    # Standardise audio features with the training pool's per-dimension mean/std (stored in the
    # evaluator). The release feeds raw features (false); see mospa.evaluator.encoders.
    normalize_audio: bool = True
    # The evaluator checkpoint `mospa eval` uses (written by mospa train-evaluator).
    path: Optional[str] = None


@dataclass
class EvalConfig:
    """``mospa eval``: how the test split is generated and scored."""

    # Generations of the whole test split (20 or 32 in the literature); CI over these.
    repeats: int = 20
    batch_size: int = 32
    # Sampling for evaluation; null = the model's diffusion.sample_steps / guidance / sampler.
    steps: Optional[int] = None
    guidance: Optional[float] = None
    sampler: Optional[str] = None
    # R-precision protocol: mospa (a pool of the clip's own audio and pool_size - 1 others)
    # or guo (32 x 32 blocks). Pools and pairs shrink to the test-set size if it is smaller.
    rprecision: str = "mospa"
    pool_size: int = 32
    top_k: int = 3
    diversity_pairs: int = 64
    seed: int = 0
    # The Real motion / Random training motion / Mean pose rows.
    reference_rows: bool = True
    # Left/right swap test (one extra generation with ears swapped and SSL mirrored).
    swap_test: bool = True
    # Evaluate only the first N test clips (null: all).
    max_clips: Optional[int] = None


@dataclass
class RootConfig:
    data: DataConfig = field(default_factory=DataConfig)
    body: BodyConfig = field(default_factory=BodyConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    run: RunConfig = field(default_factory=RunConfig)
    evaluator: EvaluatorConfig = field(default_factory=EvaluatorConfig)
    # Which file of each group was chosen (filled in by compose; informational).
    choices: Dict[str, str] = field(default_factory=dict)
