"""Baselines' shared machinery (configs, layouts, losses, stages) and EDGE / POPDG end to end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from fakesam import write_fake_sam
from mospa.baselines import MODEL_NAMES, module_class
from mospa.baselines.base import BaselineModule
from mospa.baselines.representation import (
    EDGE_CONTACTS, MinMaxNormalizer, POPDG_CONTACTS, Representation, contact_labels, edge_losses,
)
from mospa.body.rotations import axis_angle_to_matrix
from mospa.body.skeleton import Skeleton
from mospa.config import compose
from mospa.config.compose import ConfigError
from mospa.data.motion import positions_from_vector, vector_from_rotations
from mospa.training.registry import build_module

TINY = [
    "experiment=demo",
    "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64",
    "model.popdg.joint_dim=8", "data.window=40", "diffusion.sample_steps=2",
]


def motion_batch(b=3, t=40, seed=0, audio_dim=12):
    g = torch.Generator().manual_seed(seed)
    sk = Skeleton.default()
    # held still for the first half (feet in contact), then drifting (feet moving)
    drift = torch.randn(b, t, 25, 3, generator=g) * 0.05
    drift[:, : t // 2] = 0
    aa = torch.randn(b, 1, 25, 3, generator=g) * 0.3 + torch.cumsum(drift, dim=1)
    step = torch.randn(b, t, 3, generator=g) * 0.01
    step[:, : t // 2] = 0
    trans = torch.cumsum(step, dim=1)
    motion = vector_from_rotations(axis_angle_to_matrix(aa), trans, sk)
    return {
        "motion": motion, "audio": torch.randn(b, t, audio_dim, generator=g),
        "ssl": torch.randn(b, t, 3, generator=g), "genre": torch.arange(b) % 3,
        "id": [f"c{i}" for i in range(b)], "start": torch.zeros(b, dtype=torch.long),
    }


# ---------------------------------------------------------------------- configs
def test_model_files_bring_their_recipe_and_the_command_line_wins():
    c = compose(["experiment=paper", "model=edge"])
    assert (c.model.name, c.model.num_layers, c.model.latent_dim) == ("edge", 8, 512)
    assert c.loss.terms == ["simple", "velocity", "fk", "foot"]
    assert dict(c.loss.weights) == {"simple": 0.636, "velocity": 2.964, "fk": 0.646, "foot": 10.942}
    assert (c.optim.name, c.diffusion.sampler, c.diffusion.sample_steps, c.diffusion.guidance) == ("adan", "ddim", 50, 2.0)
    assert c.data.batch_size == 128 and c.trainer.max_epochs == 6000
    p = compose(["experiment=paper"])
    assert (p.model.name, p.loss.terms[0], p.optim.name, p.diffusion.sampler) == ("mospa", "data", "adamw", "ddpm")
    assert compose(["model=edge", "loss=default"]).loss.terms == ["data", "geo", "foot", "traj", "rot"]
    pd = compose(["model=popdg", "experiment=demo"])
    assert pd.diffusion.variance == "learned_range" and "vlb" in pd.loss.terms
    assert pd.model.latent_dim == 128  # the demo's reduced size


def test_a_group_file_picked_by_another_cannot_pick_again(tmp_path):
    import shutil

    root = tmp_path / "configs"
    shutil.copytree(Path(__file__).resolve().parents[1] / "configs", root)
    (root / "loss" / "edge.yaml").write_text("defaults:\n  - optim: edge\nterms: [simple]\n")
    with pytest.raises(ConfigError, match="ignored when another group file picks it"):
        compose(["model=edge"], root=root)
    (root / "model" / "bad.yaml").write_text("defaults:\n  - experiment: demo\nname: edge\n")
    with pytest.raises(ConfigError, match="cannot pick 'experiment'"):
        compose(["model=bad"], root=root)


def test_every_model_name_has_a_config_and_a_class():
    for name in MODEL_NAMES[1:]:
        assert compose([f"model={name}"]).model.name == name
        assert issubclass(module_class(name), BaselineModule)
    with pytest.raises(ValueError, match="known: mospa, edge"):
        module_class("nope")


# ---------------------------------------------------------------------- layouts
@pytest.mark.parametrize("layout,dim,contacts", [("edge", 157, EDGE_CONTACTS), ("popdg", 162, POPDG_CONTACTS)])
def test_layout_round_trips_ground_truth_through_fk(layout, dim, contacts):
    rep = Representation(layout)
    batch = motion_batch()
    x = rep.encode(batch["motion"])
    assert x.shape == (3, 40, dim) and rep.dim == dim
    back = rep.decode(x, Skeleton.default())
    torch.testing.assert_close(back, batch["motion"], atol=1e-5, rtol=0)
    # contacts: an independent numpy computation of FK speed < 0.01 per frame
    j = positions_from_vector(batch["motion"]).numpy()[:, :, list(contacts)]
    speed = np.linalg.norm(np.diff(j, axis=1), axis=-1)
    want = np.concatenate([speed, speed[:, -1:]], axis=1) < 0.01
    np.testing.assert_array_equal(rep.contact(x).numpy() > 0.5, want)
    assert (rep.contact(x) > 0.5).any() and (rep.contact(x) < 0.5).any()


def test_contact_labels_of_a_still_and_a_moving_joint():
    j = torch.zeros(5, 25, 3)
    j[:, 8, 0] = torch.arange(5) * 0.05  # right ankle moves 5 cm a frame
    c = contact_labels(j, (7, 8))
    assert c[:, 0].tolist() == [1] * 5 and c[:, 1].tolist() == [0] * 5


def test_minmax_normalizer_maps_to_unit_range_and_back():
    x = torch.randn(4, 10, 6) * 3 + 1
    x[..., 5] = 2.0  # constant channel
    n = MinMaxNormalizer(6).fit(x)
    y = n.normalize(x)
    assert y[..., :5].min() == pytest.approx(-1.0) and y[..., :5].max() == pytest.approx(1.0)
    torch.testing.assert_close(n.denormalize(y), x)
    assert torch.isfinite(y).all() and torch.allclose(y[..., 5], torch.tensor(-1.0))


def test_edge_losses_against_direct_formulas():
    rep = Representation("edge")
    sk = Skeleton.default()
    batch = motion_batch(b=2, t=12)
    x = rep.encode(batch["motion"])
    n = MinMaxNormalizer(rep.dim).fit(x)
    x0 = n.normalize(x)
    zero = edge_losses(x0, x0, rep, n, sk)
    assert all(float(v) == 0.0 for k, v in zero.items() if k != "foot")
    pred = x0 + 0.1 * torch.randn_like(x0)
    out = edge_losses(pred, x0, rep, n, sk)
    assert float(out["simple"]) == pytest.approx(float(((pred - x0) ** 2).mean()), rel=1e-6)
    nc = pred[..., 4:], x0[..., 4:]
    vel = ((nc[0][:, 1:] - nc[0][:, :-1]) - (nc[1][:, 1:] - nc[1][:, :-1])).square().mean()
    assert float(out["velocity"]) == pytest.approx(float(vel), rel=1e-6)
    pj = positions_from_vector(rep.decode(n.denormalize(pred), sk))
    tj = positions_from_vector(batch["motion"])
    assert float(out["fk"]) == pytest.approx(float((pj - tj).square().mean()), rel=1e-4)
    # foot: only frames whose *predicted* contact is above 0.95 count
    raw = n.denormalize(pred).clone()
    raw[..., :4] = 0.0
    none = edge_losses(n.normalize(raw), x0, rep, n, sk, names=["foot"])
    assert float(none["foot"]) == 0.0
    raw[..., :4] = 1.0
    allc = edge_losses(n.normalize(raw), x0, rep, n, sk, names=["foot"])
    feet = positions_from_vector(rep.decode(raw, sk))[..., list(EDGE_CONTACTS), :]
    assert float(allc["foot"]) == pytest.approx(float((feet[:, 1:] - feet[:, :-1]).square().mean()), rel=1e-4)


# ---------------------------------------------------------------------- stages
class _ThreeStages(BaselineModule):
    STAGES = ("a", "b", "c")
    TERMS = ("x",)

    def build(self):
        self.net["lin"] = torch.nn.Linear(2, 2)


def _three(*over):
    cfg = compose(["loss.terms=[x]", "loss.weights={x: 1.0}", "trainer.max_epochs=10", *over,
                   "model.stages=[{name: a, fraction: 0.5}, {name: b, fraction: 0.3, lr: 0.01}, {name: c, fraction: 0.2}]"])
    return _ThreeStages(cfg, audio_dim=4)


def test_stages_split_the_epochs_in_order():
    m = _three()
    assert [m.stage_at(e) for e in range(10)] == ["a"] * 5 + ["b"] * 3 + ["c"] * 2
    assert m.stage_at(50) == "c" and m.stage_epoch_range("b") == (5, 8)
    tiny = _three("trainer.max_epochs=3")
    assert [tiny.stage_at(e) for e in range(3)] == ["a", "b", "c"]
    with pytest.raises(ValueError, match="fewer than the 3 training stages"):
        _three("trainer.max_epochs=2")
    cfg = compose(["loss.terms=[x]", "loss.weights={x: 1.0}", "model.stages=[{name: b}, {name: a}, {name: c}]"])
    with pytest.raises(ValueError, match="do not match"):
        _ThreeStages(cfg, audio_dim=4)
    with pytest.raises(ValueError, match="list them in model.stages"):
        _ThreeStages(compose(["loss.terms=[x]", "loss.weights={x: 1.0}"]), audio_dim=4)


# ---------------------------------------------------------------------- EDGE and POPDG
@pytest.mark.parametrize("name", ["edge", "popdg"])
def test_edge_family_learns_a_tiny_batch_and_samples(name):
    torch.manual_seed(0)
    cfg = compose([*TINY, f"model={name}"])
    m = build_module(cfg, audio_dim=12)
    batch = motion_batch()
    m.prepare_from_data(batch["motion"])
    before, _, _ = m._losses(m.net, batch, train=False)
    opt = torch.optim.Adam(m.stage_parameters("main"), lr=2e-3)
    for _ in range(40):
        total, losses, _ = m._losses(m.net, batch, train=True)
        opt.zero_grad()
        total.backward()
        opt.step()
    m.ema.net.load_state_dict(m.net.state_dict())
    after, terms, _ = m._losses(m.net, batch, train=False)
    assert float(after) < 0.7 * float(before), (float(before), float(after))
    assert set(terms) == set(cfg.loss.terms)
    long = motion_batch(b=2, t=40, seed=1)
    out = m.generate(long, generator=torch.Generator().manual_seed(0))
    assert out.shape == (2, 40, 300) and torch.isfinite(out).all()
    # the 300-d output is FK-consistent: positions are the FK of its rotations
    rep = m.rep
    again = rep.decode(rep.encode(out), m.skeleton)
    torch.testing.assert_close(again[..., :75], out[..., :75], atol=1e-5, rtol=0)


def test_popdg_needs_the_learned_variance_diffusion():
    with pytest.raises(ValueError, match="learned_variance"):
        build_module(compose([*TINY, "model=popdg", "diffusion.variance=fixed_small"]), audio_dim=12)


@pytest.fixture(scope="module")
def sam(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=4, n_val=2, n_test=2, seconds=8.5, sr=16000)
    return root


TRAIN = [
    "experiment=demo", "model.latent_dim=32", "model.num_layers=1", "model.num_heads=2", "model.ff_dim=64",
    "model.popdg.joint_dim=8", "data.batch_size=2", "data.feature_parts=[mfcc,rms,active]",
    "data.extract_workers=1", "diffusion.sample_steps=2", "train.sample_clips=1", "train.sample_every_n_epochs=1",
    "trainer.max_epochs=2", "trainer.enable_progress_bar=false", "trainer.log_every_n_steps=1",
    "trainer.gradient_clip_val=1.0",
]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["edge", "popdg"])
def test_edge_family_trains_resumes_and_samples_through_the_cli_path(sam, tmp_path, name):
    from mospa.generation.sample import load_checkpoint
    from mospa.training.run import train

    run = tmp_path / "run"
    train(compose([*TRAIN, f"model={name}", f"data.root={sam}", f"run.dir={run}"]))
    ck = run / "checkpoints" / "last.ckpt"
    assert ck.is_file()
    m = load_checkpoint(ck)
    assert type(m).__name__ == ("EDGEModule" if name == "edge" else "POPDGModule")
    assert float(m.normalizer.span.min()) > 0 and not torch.all(m.normalizer.lo == -1)
    b = {"audio": torch.randn(1, 240, m.audio_dim), "ssl": torch.randn(1, 240, 3), "genre": torch.tensor([1])}
    out = m.generate(b, generator=torch.Generator().manual_seed(0))
    assert out.shape == (1, 240, 300) and torch.isfinite(out).all()
    # resume: one more epoch from last.ckpt keeps the fitted normaliser and continues
    train(compose([*TRAIN, f"model={name}", f"data.root={sam}", f"run.dir={run}", "train.resume=last",
                   "trainer.max_epochs=3"]))
    m3 = load_checkpoint(ck)
    torch.testing.assert_close(m3.normalizer.lo, m.normalizer.lo)
    ck3 = torch.load(ck, map_location="cpu", weights_only=False)
    assert ck3["epoch"] == 2
    # mospa sample with the source in the world: the fed track is the source seen from the root
    import soundfile as sf
    from test_training import fed_track_matches_the_generated_root

    from mospa.cli import main

    sr = 30720
    y = (0.3 * np.sin(2 * np.pi * 330 * np.arange(int(2.5 * sr)) / sr)).astype(np.float32)
    sf.write(tmp_path / "st.wav", np.stack([y, 0.4 * y], 1), sr)
    assert main(["sample", "--ckpt", str(ck), "--stereo", str(tmp_path / "st.wav"), "--source-world", "-1.5,1.2,1",
                 "--hop", "25", "--steps", "2", "--out", str(tmp_path / "w.npz")]) == 0
    z = np.load(tmp_path / "w.npz")
    assert z["motion"].shape == (75, 300)
    fed_track_matches_the_generated_root(z, 25)


def test_a_non_finite_loss_names_the_stage_clips_and_terms():
    m = _three()
    batch = {"id": ["clip7"]}
    m.check_finite(torch.tensor(1.0), {"x": torch.tensor(1.0)}, batch, 0)  # finite: nothing
    with pytest.raises(FloatingPointError, match=r"in stage 'a'.*clip7.*x=nan.*model.stages"):
        m.check_finite(torch.tensor(float("nan")), {"x": torch.tensor(float("nan"))}, batch, 3,
                       where=" in stage 'a'", lr_hint="optim.lr or the stage's lr (model.stages)")


def test_one_window_models_refuse_long_clips_and_edge_continues_them():
    import numpy as np

    from mospa.generation.sample import SamplingError, generate_long

    lodge = build_module(compose([*TINY, "model=lodge", "data.window=48", "model.lodge.num_primitives=1"]), audio_dim=12)
    audio, ssl = np.zeros((60, 12), np.float32), np.ones((60, 3), np.float32)
    with pytest.raises(SamplingError, match="lodge generates one 48-frame window.*cut the audio"):
        generate_long(lodge, audio, ssl, genre=1, frames=60)
    edge = build_module(compose([*TINY, "model=edge"]), audio_dim=12).eval()
    edge.prepare_from_data(motion_batch()["motion"])
    out = generate_long(edge, np.random.default_rng(0).normal(size=(70, 12)).astype(np.float32), ssl[:1].repeat(70, 0),
                        genre=1, frames=70)
    assert out.shape == (70, 300) and np.isfinite(out).all()


@pytest.mark.slow
@pytest.mark.parametrize("name,extra", [
    ("lodge", ["model.lodge.num_primitives=2", "model.lodge.style_noise_dim=8"]),
    ("bailando", ["model.bailando.codebook_size=8", "model.bailando.code_dim=8", "model.bailando.vq_width=8",
                  "model.bailando.root_width=4", "model.bailando.base_layers=1", "model.bailando.head_layers=1",
                  "data.feature_parts=[onset,beats,rms,active]"]),
])
def test_staged_baselines_train_under_ddp(sam, tmp_path, name, extra):
    """trainer=ddp_sim (two gloo processes): a stage leaves the other stages' networks without
    gradients, which DDP accepts only when told (mospa sets find_unused_parameters)."""
    import csv
    import json
    import os
    import subprocess
    import sys

    run = tmp_path / "ddp"
    args = [*TRAIN, f"model={name}", f"data.root={sam}", f"run.dir={run}", "trainer=ddp_sim",
            "trainer.max_epochs=3", "logger.wandb.enabled=false", *extra]
    r = subprocess.run([sys.executable, "-m", "mospa.cli", "train", *args], capture_output=True, text=True,
                       env=dict(os.environ), cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((run / "run.json").read_text())["world_size"] == 2
    with open(run / "metrics.csv") as fh:
        stages = {float(row["train/stage"]) for row in csv.DictReader(fh) if row.get("train/stage")}
    assert stages == set(range(len(module_class(name).STAGES)))
    from mospa.generation.sample import load_checkpoint

    m = load_checkpoint(run / "checkpoints" / "last.ckpt")
    b = {"audio": torch.randn(1, 240, m.audio_dim), "ssl": torch.randn(1, 240, 3), "genre": torch.tensor([0])}
    assert torch.isfinite(m.generate(b, generator=torch.Generator().manual_seed(0))).all()
