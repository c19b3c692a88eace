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
from mospa.data.layout import GENRES  # noqa: F401  (the SAM genres are a fact of the data layout)

#: The values of ``eval.ssl``: what the model is handed of a test clip's source (gt: the ground
#: truth's local track and ears; world: the ground truth's ears, the SSL closed-loop; heard: the
#: mono source heard through the generated head). The one list: evaluation and the config
#: check read it here.
SSL_MODES = ("gt", "world", "heard")


@dataclass
class SynthConfig:
    """The built-in synthetic SAM-like set, used whenever ``data.root`` is not given."""

    dir: str = "data/synthetic"
    sequences: int = 60
    seed: int = 0
    workers: int = 2
    # The ears' renderer: spherical (mospa.synth.binaural.render_binaural, built in) or kemar
    # (render_binaural_hrtf, the MIT KEMAR HRTF; needs pip install 'mospa[hrtf]'). Part of the
    # set's identity: a set made with one is regenerated when the other is asked for.
    renderer: str = "spherical"
    # How many sequences the test split gets (null: a tenth, the 8:1:1 split). A larger test
    # split for the same training set size, e.g. sequences 380 and test_sequences 100: 100
    # test clips, 38 val, 242 train. Part of the set's identity, like sequences and seed.
    test_sequences: Optional[int] = None


@dataclass
class FeaturesConfig:
    """Options of the audio feature recipe (mospa.data.audio); each enters the cache key."""

    # symmetric: scipy.signal.windows.hann passed to librosa, as the release does; periodic:
    # librosa's default "hann".
    window: str = "symmetric"
    # How the beat one-hot goes from 120 to 30 fps: decimate (every 4th frame like every part,
    # the release) or max (max-pooled over each 4 frames, so no beat is lost).
    beat_pool: str = "decimate"
    # true: the causal variant of the recipe (for live / streaming use): the features of frame
    # t depend only on the audio up to at most 1024 samples (33 ms) past that frame's end and
    # on no clip-wide statistic (at most the last ~18 s), so a clip's prefix gives the clip's
    # first frames. Other numbers than the default (false, the release's) for every part but
    # rms/active; see mospa.data.audio.
    causal: bool = False


@dataclass
class DataConfig:
    # A folder in the released SAM layout; null means the built-in synthetic set (data.synth).
    root: Optional[str] = None
    # Feature cache; null means <root>/cache.
    cache_dir: Optional[str] = None
    feature_parts: List[str] = field(default_factory=lambda: list(FEATURE_PARTS))
    features: FeaturesConfig = field(default_factory=FeaturesConfig)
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
    # With normalize_motion: per_dim (each of the 300 dims to unit variance) or per_part (one
    # std per part of the layout: root position, joint positions, root rotation, local
    # rotations, velocities; nearly still dimensions stay small).
    motion_std: str = "per_dim"
    # Probability that a training window is served mirrored left/right (motion mirrored, ears
    # swapped, SSL x negated): every turn is seen both ways. 0 = never (the release).
    mirror_augment: float = 0.0
    # Probability that a training window's SSL is held from a random frame k on (frames k..
    # see the source from frame k's pose): the track a closed loop (mospa.generation.world, eval.ssl=world)
    # feeds for frames not yet generated. 0 = never (the release: the full ground-truth track).
    ssl_hold: float = 0.0
    # Of the held windows, the fraction held from frame 0 (the whole window sees the source from
    # its first pose, as a closed loop's first pass does); the rest from a uniform frame.
    ssl_hold_start: float = 0.0
    # Probability that a training window is served with HELD EARS (mospa.data.held_ears): the
    # ears re-rendered from the heard/ dry mono with the ground-truth head before a hold frame k
    # and frame k's head from k on, and the SSL held from the same k (such a window takes no
    # other ssl_hold): what heard mode (mospa.generation.heard) feeds. The features are precomputed once in
    # prepare_data (train split, beside the feature cache). Needs the heard/ side folder (the
    # synthetic set; real SAM has no dry sources). 0 = never (the release).
    ears_hold: float = 0.0
    # The hold frames k (window-relative, each in [0, data.window)) a held window draws from,
    # uniformly: 0 is heard mode's first hop, 210 its steady-state hop at the default
    # sample.hop=30 / sample.context=210 of a 240-frame window.
    ears_hold_frames: List[int] = field(default_factory=lambda: [0, 60, 120, 180, 210])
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
class StageConfig:
    """One training stage of a multi-stage method (see mospa.baselines.base)."""

    name: str = "main"
    # Share of trainer.max_epochs (shares are normalised over the stages; each stage >= 1 epoch).
    fraction: float = 1.0
    # Learning rate of this stage's optimiser; null = optim.lr.
    lr: Optional[float] = None


@dataclass
class FootContactConfig:
    """The foot-contact settings every EDGE-family baseline has (EDGE, POPDG, LODGE), first in
    each of their sections."""

    # A frame's foot joint counts as in contact when its FK speed is below this (m per frame).
    contact_speed: float = 0.01
    # Foot-skate term: the model's own predicted contact above this marks a planted foot.
    contact_threshold: float = 0.95


@dataclass
class EdgeConfig(FootContactConfig):
    """EDGE (CVPR 2023); also the denoiser of LODGE's two stages."""

    # Self-attention layers of the condition encoder (over audio, SSL and genre tokens).
    cond_layers: int = 2
    rotary_theta: float = 10000.0


@dataclass
class PopdgConfig(FootContactConfig):
    """POPDG (CVPR 2024)."""

    music_layers: int = 2
    # Channel attention of the music encoder: heads over the frame axis (T % heads == 0).
    channel_heads: int = 5
    # Space-augmentation attention across the joints of a frame.
    space_heads: int = 4
    joint_dim: int = 32
    learned_variance: bool = True


@dataclass
class LodgeConfig(FootContactConfig):
    """LODGE (CVPR 2024): global primitives at motion beats, then local inpainting."""

    primitive_frames: int = 8
    # Beat primitives per clip (fixed slots; the global target is (num_primitives + 2) windows).
    num_primitives: int = 4
    # Training jitter of each beat window, up to this many frames either way (LODGE: 2).
    beat_jitter: int = 2
    beat_sigma: float = 5.0
    beat_margin: int = 12
    hard_frames: int = 4
    # Soft cues are replaced while t > soft_until; soft = 1 applies them fully.
    soft_until: int = 50
    soft: float = 1.0
    mirror_cues: bool = True
    style_noise_dim: int = 256
    discriminator: bool = False
    disc_layers: int = 2
    cond_layers: int = 2


@dataclass
class BailandoConfig:
    """Bailando (CVPR 2022): two body-half VQ-VAEs, a three-stream GPT, actor-critic."""

    codebook_size: int = 512
    code_dim: int = 512
    vq_width: int = 512
    vq_depth: int = 3
    downsample: int = 8
    # (The commitment weight 0.02 is loss.weights.vq_commit.) EMA decay of the codebooks;
    # codes whose EMA count falls below dead_code_threshold are re-sampled from encoder outputs.
    codebook_decay: float = 0.99
    dead_code_threshold: float = 1.0
    # Width of the lower half's root-velocity decoder head (Bailando's second VQ stage).
    root_width: int = 128
    # GPT: model.latent_dim wide, model.num_heads heads, model.dropout, these many base and
    # head layers; context = data.window / downsample tokens.
    base_layers: int = 6
    head_layers: int = 6
    # Actor-critic: tokens acted on (greedy = argmax, as Bailando; or multinomial), and the
    # reward = reward_beat * beat term + reward_face * facing term (mospa.baselines.bailando_module).
    ac_sampling: str = "greedy"
    reward_beat: float = 1.0
    reward_face: float = 1.0
    # Gaussian sigma (frames) of the joint-speed smoothing for kinematic beats.
    beat_sigma: float = 2.0
    # Positions -> 300-d: Adam refinement steps after the analytic IK (0 = analytic only).
    ik_iters: int = 0


@dataclass
class ModelConfig:
    """The denoiser. ``name`` picks the architecture; the rest are its sizes and switches."""

    name: str = "mospa"
    latent_dim: int = 512
    num_layers: int = 4
    num_heads: int = 8
    ff_dim: int = 1024
    dropout: float = 0.2
    # MOSPA: dropout on the attention weights; null = model.dropout (the release). 0 lets
    # training on CPU use the fused attention kernel (several times faster), without that dropout.
    attn_dropout: Optional[float] = None
    # MOSPA encoder: fused (mospa.models.transformer) or torch (nn.TransformerEncoder); one function.
    impl: str = "fused"
    activation: str = "gelu"
    # False = post-norm, as in the release.
    norm_first: bool = False
    audio_hidden: int = 1024
    use_genre: bool = True
    # The release's mask_genre (MOSPA): keep the genre token but give every clip genre 0, in
    # training and sampling. use_genre=false removes the token instead.
    mask_genre: bool = False
    use_ssl: bool = True
    # per_frame (unit vector each frame), none (metres), release_time (the release's defect).
    ssl_norm: str = "per_frame"
    # MOSPA positions: sequence (the release: one sinusoid over all 3T + 2 tokens) or frame
    # (audio, SSL and motion tokens of frame i share the sinusoid of i, plus a learned type
    # vector per stream): the motion token then finds its own frame's conditions at once.
    pos_encoding: str = "sequence"
    # MOSPA: conditions whose embedding is also added to the motion tokens: time and genre (their
    # one token) on every motion token, ssl and audio (per frame) on the motion token of their frame.
    # The release has only the tokens: one timestep token among 3T + 2 that every motion
    # token must learn to attend to before the network can tell a noise level from another.
    add_to_motion: List[str] = field(default_factory=list)
    # MOSPA: false keeps only the T motion tokens (not the release's 3T + 2): the conditions then
    # reach the network through add_to_motion alone (it must name time, audio, ssl and genre
    # where used), and attention costs a ninth. The condition tokens are what the paper feeds.
    condition_tokens: bool = True
    # MOSPA: the audio and SSL tokens pooled over runs of this many frames (1 = one a frame, the
    # release): ceil(T / k) of each, a shorter sequence; add_to_motion stays per frame.
    condition_stride: int = 1
    # MOSPA only: "linear" (release) or "relative" (an MLP of frame i's SSL and the first
    # frame's); see mospa.models.mospa.SSL_EMBEDS.
    ssl_embed: str = "linear"
    # MOSPA only: a fixed Gaussian low-pass over frames (sigma in frames; 0 = off, the release) on
    # the denoiser's output, inside the network: trained through, so the loss sees the filtered x0
    # and the model cannot put frame-to-frame jitter in its motion (issue 24). Needs
    # diffusion.predict=x0. The data's limbs keep 0.90 of their speed through sigma 1.5.
    output_lowpass: float = 0.0
    # MOSPA: the denoiser made exactly left/right equivariant, in training and sampling: the mean
    # of its prediction and the mirrored prediction for the mirrored input and conditions
    # (mospa.training.module.MotionDiffusionModule.denoise). Twice the compute per call.
    # Needs diffusion.predict=x0.
    mirror_symmetric: bool = False
    # MOSPA: where a sample's root path comes from: position (the root channel, the release) or
    # velocity (frame 0's root plus the summed root velocity channel; no frame-to-frame jumps).
    root_from: str = "position"
    # Training stages, run in order (multi-stage baselines: LODGE, Bailando); empty = one stage.
    stages: List["StageConfig"] = field(default_factory=list)
    # Per-method settings; only the section of model.name is read.
    edge: "EdgeConfig" = field(default_factory=lambda: EdgeConfig())
    popdg: "PopdgConfig" = field(default_factory=lambda: PopdgConfig())
    lodge: "LodgeConfig" = field(default_factory=lambda: LodgeConfig())
    bailando: "BailandoConfig" = field(default_factory=lambda: BailandoConfig())


@dataclass
class DiffusionConfig:
    steps: int = 1000
    schedule: str = "cosine"
    predict: str = "x0"
    # Sampling: step count (respaced from ``steps``), sampler and guidance.
    sample_steps: int = 1000
    sampler: str = "ddpm"
    ddim_eta: float = 0.0
    # fixed_small, fixed_large, or learned_range (the network emits variance channels; POPDG).
    variance: str = "fixed_small"
    # Classifier-free guidance scale at sampling; 1.0 = off.
    guidance: float = 1.0
    # The conditions guidance's unconditional pass drops: null = every one training dropped
    # (diffusion.cond_drop); a list (e.g. [ssl]) drops only those, so guidance amplifies what
    # they add (with [ssl]: the source's direction, the sound heard in both passes).
    guidance_drop: Optional[List[str]] = None
    # Clamp predicted x0 to [-clip, clip] while sampling; null = no clipping (the release).
    clip: Optional[float] = None
    # A Gaussian low-pass over the frames of every sampled motion, sigma in frames (0 = off, the
    # release): mospa.diffusion.samplers.smooth_frames, a recipe option against the limbs' jitter.
    smooth_frames: float = 0.0
    # Per-condition dropout probability in training (the release drops audio only, p = 0.1).
    cond_drop: Dict[str, float] = field(default_factory=lambda: {"audio": 0.1, "ssl": 0.0, "genre": 0.0})
    # Drop all conditions of a sample together (one draw at cond_drop.audio's probability):
    # EDGE's whole-condition dropout. False: each condition independently (the release).
    cond_drop_together: bool = False
    # The share of training samples whose timestep is one the sampler visits at sample_steps
    # (space_timesteps(steps, sample_steps); the rest uniform over 0..steps-1): a model sampled
    # in 4 steps is asked at 4 noise levels only. 0 = uniform (the release).
    train_grid_share: float = 0.0


@dataclass
class LossScheduleEntry:
    # In force from this epoch on (counted from 1, as the release counts).
    epoch: int = 0
    # Or from this fraction of the run's training (0-1; given, it replaces epoch): from epoch
    # floor(fraction * the run's epochs) + 1, the run's epochs being its optimiser steps over
    # the steps of an epoch. So the entry moves with the budget: 2/3 of 33 epochs is epoch 23,
    # of 99 epochs epoch 67 (mospa.training.module.MotionDiffusionModule.resolved_schedule).
    fraction: Optional[float] = None
    weights: Dict[str, float] = field(default_factory=dict)


@dataclass
class LossConfig:
    # Terms computed at all; a term not listed is off whatever its weight.
    # (Empty here: every loss group file lists its own, so a model's terms never mix with
    # another's; configs/loss/default.yaml holds MOSPA's.)
    terms: List[str] = field(default_factory=list)
    weights: Dict[str, float] = field(default_factory=dict)
    # From each entry's epoch on, its weights replace the base ones (pure function of the epoch).
    # Epochs count from 1, as in the release: epoch 5000 = Lightning's 0-based epoch 4999.
    schedule: List[LossScheduleEntry] = field(default_factory=list)
    # Ground-truth foot speed (metres per 30-fps frame) under which a foot counts as planted.
    foot_threshold: float = 0.01
    # MOSPA only (baselines ignore it, so it survives a model= switch): weight of the "root"
    # term (root position, rotation and velocity, plus delta; mospa.training.losses), added to the
    # terms above whatever the epoch. 0 = off (the release).
    root_weight: float = 0.0


@dataclass
class OptimConfig:
    # adamw (MOSPA), adam (Bailando) or adan (EDGE, POPDG, LODGE; mospa.training.optim.Adan).
    name: str = "adamw"
    lr: float = 1e-4
    weight_decay: float = 0.0
    # Two betas for adam/adamw, three for adan (decay convention: EDGE's (0.02, 0.08, 0.01) is
    # (0.98, 0.92, 0.99) here).
    betas: List[float] = field(default_factory=lambda: [0.9, 0.999])
    # Cosine annealing from lr to lr_min over the run (trainer.max_epochs).
    lr_min: float = 1e-5
    # Linear warm-up over the first N optimiser steps before the cosine (MOSPA); 0 = none (the release).
    warmup_steps: int = 0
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
    # Checkpoint selection (never the test split). val/loss_unweighted: the sum of the loss
    # terms at weight 1, which no loss.schedule changes (val/loss does: loss=paper raises traj
    # and rot at epoch 5000, so a "best" val/loss is almost surely from before the raise).
    monitor: str = "val/loss_unweighted"
    monitor_mode: str = "min"
    # Optional evaluator checkpoint: when set, the clips sampled every sample_every_n_epochs
    # also give val/FID and val/R@1 (with the same metric classes as mospa eval).
    evaluator: Optional[str] = None
    save_every_n_epochs: int = 1
    # Every N epochs (0 = never): render the first media_clips validation clips, generated next
    # to their ground truth with the sound source, into run.dir/media/epoch_NNNN/ and log them to
    # wandb as media/val_clip_<i> (mospa.media.callback).
    media_every_n_epochs: int = 0
    media_clips: int = 2
    media_fps: int = 30
    media_size: List[int] = field(default_factory=lambda: [480, 360])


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
    # A wall-clock bound ("DD:HH:MM:SS" or {minutes: M}; benchmarks/learning.py --minutes); null: none.
    max_time: Optional[Any] = None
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
    # A run.dir that already holds a run is refused unless train.resume continues it; true
    # empties that folder first and starts afresh.
    overwrite: bool = False
    # Which checkpoint `mospa run` scores: best (by train.monitor on the validation split) or
    # last (the release scores a fixed late checkpoint; experiment=paper). Recorded in run.json.
    score_checkpoint: str = "best"


@dataclass
class EvaluatorConfig:
    """The audio/motion embedding network behind R-precision, FID and Diversity
    (``mospa train-evaluator``; see :mod:`mospa.evaluation.evaluator`)."""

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
    # evaluator). The release feeds raw features (false); see mospa.evaluation.evaluator.encoders.
    normalize_audio: bool = True
    # The motion encoder's reconstruction decoder: linear (one Linear per frame) or transformer
    # (the release's: a TransformerDecoder whose queries are the time-mean latent plus positional
    # encoding, attending to the latent sequence); null = transformer for protocol=release,
    # linear for protocol=mospa.
    recon_decoder: Optional[str] = None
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
    # The Real motion / Random training motion / Mean pose rows, and how many draws they get
    # (null: repeats, at least 30; they need no sampling). They draw from their own seeds, so
    # every model scored on one set gets the same reference rows.
    reference_rows: bool = True
    reference_repeats: Optional[int] = None
    # Also a "Real motion (val split)" reference row: for each test clip a random window of the
    # validation split, real motion disjoint from the test set it is scored against (the Real
    # motion row resamples the test set itself). Needs the val split.
    held_out_real: bool = False
    # Left/right swap test (one extra generation with ears swapped and SSL mirrored).
    swap_test: bool = True
    # Genre swap test (two extra generations: every test clip as dull and as sensitive, the same
    # noise): genre_swap_gap, the sensitive minus dull joint speed on the same clip, m/s.
    genre_swap_test: bool = True
    # Evaluate only the first N test clips (null: all).
    max_clips: Optional[int] = None
    # What the metrics and the evaluator judge (mospa.evaluation.metrics.scoring): fk = every motion rebuilt
    # by FK of its 6D rotations and root (the release), raw = the network's own position channels.
    scoring: str = "fk"
    # Floor height (metres, Y up) for foot skating, penetration and floating; null = estimated
    # as the floor_percentile-th percentile of the test split's ground-truth per-frame lowest
    # foot joint (7, 8, 10, 11) height.
    floor: Optional[float] = None
    floor_percentile: float = 5.0
    # The SSL the model is given: gt = each frame's ground-truth local track (the paper's
    # protocol; it already encodes the ground-truth turn); world = the source's world position
    # from the ground truth (static: the first frame's; moving: the world path) and the model
    # closes the loop itself (mospa.generation.world, settings sample.*).
    ssl: str = "gt"
    # With ssl=world: a source whose world path strays further than this (metres) from its
    # first-frame position is moving (fed its path); otherwise static.
    static_tolerance: float = 0.05


@dataclass
class SampleConfig:
    """Generation with a source placed in the world (``mospa sample --source-world`` /
    ``--source-path``, ``eval.ssl=world``, ``mospa live``): closed-loop SSL, hop by hop
    (mospa.generation.world explains the choice of defaults)."""

    # New frames generated per pass (30 = 1 s at 30 fps).
    hop: int = 30
    # Frames already generated that each pass keeps pinned in front of the new ones; null = the
    # rest of the window (window - hop).
    context: Optional[int] = None
    # Recompute the new frames' local source from the denoiser's x0 estimate after every
    # sampling step (false: seen from the pose held at the hop's start).
    refresh: bool = False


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
    sample: SampleConfig = field(default_factory=SampleConfig)
    run: RunConfig = field(default_factory=RunConfig)
    evaluator: EvaluatorConfig = field(default_factory=EvaluatorConfig)
    # Which file of each group was chosen (filled in by compose; informational).
    choices: Dict[str, str] = field(default_factory=dict)
