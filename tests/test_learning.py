"""Does MOSPA learn the turn? An overfit test on 8 synthetic clips, and the root it samples.

The 8 training clips of a tiny built-in synthetic set are learned for a few hundred steps with
the demo's recipe (at a smaller width); the samples for those same conditions must turn the way
each clip turns, by at least half as much, and no sampled root may move faster than a person
can run. A model that generates a mean pose, or a sampler whose root jumps metres between
frames, fails it.
"""

from __future__ import annotations

import pytest
import torch

from mospa.evaluation.behaviour import fk_joints, generate_batched
from mospa.config import compose
from mospa.data.datamodule import SAMDataModule
from mospa.evaluation.metrics.reaction import TURN_DEG, yaw_change_deg
from mospa.generation.sample import load_checkpoint
from mospa.synth.generate import generate_dataset
from mospa.training.run import train

# faster than any person runs: the root may not move more than this between 30-fps frames
MAX_ROOT_SPEED = 10.0  # m/s


@pytest.mark.slow
def test_overfits_eight_clips_and_reproduces_their_turns(tmp_path):
    root = generate_dataset(tmp_path / "syn", sequences=10, seed=7, workers=1, progress=False)
    cfg = compose([
        "experiment=demo", f"data.synth.dir={root}", "data.synth.sequences=10", "data.synth.seed=7",
        "data.extract_workers=1", "data.mirror_augment=0", f"run.dir={tmp_path / 'run'}",
        # the full ground-truth track (the paper's input), served as it is to sample from below;
        # the held-track recipe of experiment=demo is measured by benchmarks/learning.py
        "data.ssl_hold=0",
        "logger.wandb.enabled=false", "train.sample_clips=0", "data.batch_size=8",
        "model.latent_dim=64", "model.ff_dim=128", "model.audio_hidden=64",
        "trainer.max_epochs=400", "trainer.enable_progress_bar=false",
        "trainer.check_val_every_n_epoch=100", "optim.warmup_steps=30", "optim.ema_decay=0.9",
    ])
    dm = SAMDataModule(cfg.data, cfg.body)
    dm.prepare_data()
    dm.setup("fit")
    assert len(dm.datasets["train"]) == 8
    run_dir = train(cfg, datamodule=dm)
    module = load_checkpoint(run_dir / "checkpoints" / "last.ckpt").eval()

    items = [dm.datasets["train"][i] for i in range(8)]
    batch = {k: torch.stack([it[k] for it in items]) for k in ("audio", "ssl", "genre", "motion")}
    gt = fk_joints(dm.stats.denormalize(batch["motion"]) if dm.stats is not None else batch["motion"])
    motion = generate_batched(module, batch, steps=int(module.cfg.diffusion.sample_steps), seed=0)
    joints = fk_joints(motion)

    root_speed = (joints[:, 1:, 0] - joints[:, :-1, 0]).norm(dim=-1) * 30.0
    assert float(root_speed.max()) < MAX_ROOT_SPEED, f"sampled root moves {float(root_speed.max()):.1f} m/s"

    dy, dy_gt = yaw_change_deg(joints), yaw_change_deg(gt)
    turning = dy_gt.abs() > TURN_DEG
    assert int(turning.sum()) >= 3, f"the synthetic clips should turn: {dy_gt.tolist()}"
    same_way = torch.sign(dy[turning]) == torch.sign(dy_gt[turning])
    enough = dy[turning].abs() >= 0.5 * dy_gt[turning].abs()
    assert bool((same_way & enough).all()), f"generated turns {dy[turning].round().tolist()} vs {dy_gt[turning].round().tolist()}"
