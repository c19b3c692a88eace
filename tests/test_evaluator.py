"""The evaluator: loss, encoders, training protocols, the evaluator file and its compatibility checks."""

from __future__ import annotations

import json

import lightning as L
import numpy as np
import pytest
import torch
from torch.utils.data import ConcatDataset, DataLoader

from fakesam import write_fake_sam
from mospa.config import compose
from mospa.data.audio import RECIPE_VERSION
from mospa.data.datamodule import SAMDataModule
from mospa.evaluation.evaluator import (
    EvaluatorError, build_encoders, check_compatible, contrastive_loss, load_evaluator, pairwise_distances,
)
from mospa.evaluation.evaluator.encoders import TransformerReconDecoder, encoder_config, unit_direction
from mospa.evaluation.evaluator.train import train_evaluator
from mospa.training.run import TrainingError

PARTS = "data.feature_parts=[mfcc,rms,active]"
TINY = [
    "evaluator=demo", PARTS, "data.extract_workers=1", "evaluator.batch_size=4", "evaluator.lr=3e-3",
    "evaluator.holdout=0", "trainer.enable_progress_bar=false", "trainer.deterministic=true",
    "trainer.log_every_n_steps=1", "logger.wandb.enabled=false",
]


@pytest.fixture(scope="module", autouse=True)
def _one_thread():
    # Small GRUs run hundreds of tiny ops per clip: on a busy 2-core machine, intra-op threads
    # waiting on each other make them 10-20x slower. One thread is also the fastest when idle.
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def sam(tmp_path_factory):
    root = tmp_path_factory.mktemp("sam")
    write_fake_sam(root, n_train=6, n_val=2, n_test=2, seconds=8.5, sr=16000)
    return root


def tiny_cfg(root, run_dir, *over):
    return compose([*TINY, f"data.root={root}", f"run.dir={run_dir}", *over])


def pool_batch(cfg, splits=("train", "val")):
    dm = SAMDataModule(cfg.data, cfg.body)
    dm.setup()
    ds = ConcatDataset([dm.datasets[s] for s in splits])
    return dm, next(iter(DataLoader(ds, batch_size=len(ds))))


# ---------------------------------------------------------------- the loss
def test_contrastive_loss_matches_a_numpy_loop():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(6, 5, generator=g, dtype=torch.float64)
    m = a + 0.7 * torch.randn(6, 5, generator=g, dtype=torch.float64)
    m[3] *= 4.0  # some pairs beyond the margin, some inside it
    margin = 3.0
    an, mn = a.numpy(), m.numpy()
    total = 0.0
    for i in range(6):
        for j in range(6):
            d = np.sqrt(((an[i] - mn[j]) ** 2).sum())
            total += d**2 if i == j else max(0.0, margin - d) ** 2
    want = total / 36
    got = contrastive_loss(a, m, margin)
    assert got.item() == pytest.approx(want, rel=1e-12)
    assert 0 < (pairwise_distances(a, m) > margin).sum() < 30
    # the default margin is the release's 10, and a zero distance keeps gradients finite
    x = torch.randn(4, 3, generator=g, requires_grad=True)
    loss = contrastive_loss(x, x.detach().clone().requires_grad_(True))
    loss.backward()
    assert torch.isfinite(x.grad).all()
    assert compose([]).evaluator.margin == 10.0


# ---------------------------------------------------------------- the encoders
def test_release_sizes_are_the_default_config():
    ev = compose([]).evaluator
    assert (ev.audio_hidden, ev.gru_hidden, ev.gru_layers) == (1024, 1024, 4)
    assert (ev.motion_latent, ev.motion_layers, ev.motion_heads, ev.motion_ff, ev.dropout) == (512, 4, 4, 1024, 0.1)
    assert (ev.lr, ev.batch_size, ev.max_epochs, ev.recon_epochs, ev.protocol) == (5e-5, 64, 1500, 1000, "mospa")


def test_encoder_sizes_follow_config_and_shapes():
    cfg = compose(["evaluator=demo", "evaluator.audio_hidden=12", "evaluator.gru_hidden=8", "evaluator.gru_layers=2",
                   "evaluator.motion_latent=16", "evaluator.motion_layers=3", "evaluator.motion_heads=2",
                   "evaluator.motion_ff=24"]).evaluator
    audio, motion = build_encoders(cfg, audio_dim=10)
    assert (audio.proj.in_features, audio.proj.out_features) == (10, 8)  # audio_hidden - 4 extra dims
    gru = audio.gru
    assert (gru.input_size, gru.hidden_size, gru.num_layers, gru.bidirectional) == (12, 8, 2, True)
    assert (motion.proj.in_features, motion.proj.out_features) == (300, 16)
    assert len(motion.transformer.layers) == 3
    layer = motion.transformer.layers[0]
    assert layer.self_attn.num_heads == 2 and layer.linear1.out_features == 24
    assert (motion.gru.input_size, motion.gru.hidden_size, motion.gru.num_layers) == (16, 8, 2)
    assert motion.decoder.out_features == 300
    b, t = 3, 20
    ea = audio(torch.randn(b, t, 10), torch.randn(b, t, 3), torch.tensor([0, 1, 2]))
    em = motion(torch.randn(b, t, 300))
    assert ea.shape == em.shape == (b, 16) and audio.embedding_dim == motion.embedding_dim == 16
    assert motion.reconstruct(torch.randn(b, t, 300)).shape == (b, t, 300)
    with pytest.raises(ValueError, match="divisible"):
        build_encoders(compose(["evaluator=demo", "evaluator.motion_heads=3"]).evaluator, audio_dim=10)


def test_embedding_is_the_last_layers_forward_and_backward_final_states():
    torch.manual_seed(0)
    cfg = compose(["evaluator=demo", "evaluator.gru_layers=2", "evaluator.gru_hidden=8", "evaluator.audio_hidden=12",
                   "evaluator.motion_latent=16", "evaluator.dropout=0"]).evaluator
    audio, motion = build_encoders(cfg, audio_dim=6)
    audio.eval(), motion.eval()
    x, ssl, genre = torch.randn(2, 15, 6), torch.randn(2, 15, 3) * 3, torch.tensor([2, 0])
    # the GRU input by hand: projected audio, then the unit source direction and the genre id
    genre_channel = genre.float().view(2, 1, 1).expand(2, 15, 1)
    inp = torch.cat([audio.proj(x), ssl / ssl.norm(dim=-1, keepdim=True), genre_channel], -1)
    torch.testing.assert_close(audio.gru_input(x, ssl, genre), inp)
    out, _ = audio.gru(inp)  # (B, T, 2H): the last layer's outputs
    h = audio.gru.hidden_size
    manual = torch.cat([out[:, -1, :h], out[:, 0, h:]], -1)  # forward ends at T-1, backward at 0
    torch.testing.assert_close(audio(x, ssl, genre), manual)
    # only the direction of the source matters; the genre does matter
    torch.testing.assert_close(audio(x, ssl * 5.0, genre), manual)
    assert not torch.allclose(audio(x, ssl, torch.tensor([0, 0])), manual)
    assert torch.equal(unit_direction(torch.zeros(1, 3)), torch.zeros(1, 3))
    mo = torch.randn(2, 15, 300)
    out, _ = motion.gru(motion.transformer(motion.pos(motion.proj(mo))))
    torch.testing.assert_close(motion(mo), torch.cat([out[:, -1, :h], out[:, 0, h:]], -1))


def test_release_protocol_reconstructs_through_a_transformer_decoder_over_the_time_mean():
    from torch import nn

    from mospa.models.embeddings import sinusoid

    torch.manual_seed(0)
    cfg = compose(["evaluator=demo", "evaluator.protocol=release", "evaluator.dropout=0", "evaluator.motion_layers=2"])
    _, motion = build_encoders(cfg.evaluator, audio_dim=10)
    dec = motion.decoder.eval()
    assert isinstance(dec, TransformerReconDecoder) and isinstance(dec.decoder, nn.TransformerDecoder)
    assert len(dec.decoder.layers) == 2 and dec.out.out_features == 300
    h = torch.randn(2, 15, 64)
    out = dec(h)
    assert out.shape == (2, 15, 300)
    # queries: the time-mean latent plus the positional encoding; memory: the latent sequence
    query = h.mean(dim=1, keepdim=True) + sinusoid(torch.arange(15), 64)
    torch.testing.assert_close(out, dec.out(dec.decoder(query, h)))
    # so the order of the latent frames does not matter (a per-frame Linear would permute with
    # them), while the output frames still differ (the positions of the queries)
    torch.testing.assert_close(dec(h[:, torch.randperm(15)]), out, atol=1e-5, rtol=1e-5)
    assert not torch.allclose(out[:, 0], out[:, 1])
    assert motion.reconstruct(torch.randn(2, 15, 300)).shape == (2, 15, 300)
    # protocol=mospa keeps one Linear; the key overrides either default; old files read as linear
    assert isinstance(build_encoders(compose(["evaluator=demo"]).evaluator, 10)[1].decoder, nn.Linear)
    over = compose(["evaluator=demo", "evaluator.protocol=release", "evaluator.recon_decoder=linear"]).evaluator
    assert isinstance(build_encoders(over, 10)[1].decoder, nn.Linear)
    saved = {k: v for k, v in encoder_config(cfg.evaluator).items() if k != "recon_decoder"}
    assert encoder_config(saved)["recon_decoder"] == "linear"
    with pytest.raises(ValueError, match="recon_decoder"):
        build_encoders(compose(["evaluator=demo", "evaluator.recon_decoder=gru"]).evaluator, 10)


# ---------------------------------------------------------------- training
@pytest.fixture(scope="module")
def trained(sam, tmp_path_factory):
    run = tmp_path_factory.mktemp("evaluator")
    cfg = tiny_cfg(sam, run, "evaluator.max_epochs=20", "evaluator.recon_epochs=4")
    path = train_evaluator(cfg)
    return cfg, run, path


def test_training_makes_matched_pairs_closer(trained):
    cfg, run, path = trained
    assert path == (run / "evaluator.ckpt").resolve()
    for name in ("config.yaml", "run.json", "metrics.csv", "checkpoints/last.ckpt"):
        assert (run / name).is_file(), name
    ev = load_evaluator(path)
    dm, batch = pool_batch(cfg)
    a, m = ev.encode_batch(batch)
    assert a.shape == m.shape == (8, 128)
    d = pairwise_distances(a, m)
    off = ~torch.eye(len(d), dtype=torch.bool)
    assert d.diagonal().mean() < d[off].mean() - 0.2
    # an untrained evaluator of the same shape does not separate them like that
    fresh_a, fresh_m = build_encoders(cfg.evaluator, dm.audio_dim)
    with torch.no_grad():
        a0 = fresh_a.eval()(batch["audio"], batch["ssl"], batch["genre"])
        d0 = pairwise_distances(a0, fresh_m.eval()(batch["motion"]))
    gap = lambda x: (x[off].mean() - x.diagonal().mean()).item()  # noqa: E731
    assert gap(d) > gap(d0) + 0.2


def test_evaluator_file_records_what_it_depends_on(trained):
    cfg, run, path = trained
    ev = load_evaluator(path)
    dm = SAMDataModule(cfg.data, cfg.body)
    meta = ev.meta
    assert meta["protocol"] == ev.protocol == "mospa"
    assert meta["recipe_version"] == RECIPE_VERSION
    assert meta["feature_parts"] == ["mfcc", "rms", "active"] and meta["audio_dim"] == dm.audio_dim == 44
    assert meta["fingerprint"] == dm.fingerprint
    assert meta["encoder"] == {"audio_hidden": 64, "gru_hidden": 64, "gru_layers": 1, "motion_latent": 64,
                               "motion_layers": 1, "motion_heads": 2, "motion_ff": 128, "dropout": 0.1,
                               "normalize_audio": True, "recon_decoder": "linear"}
    tr = meta["training"]
    assert tr["splits"] == ["train", "val"] and tr["train_windows"] == 8 and tr["epochs_trained"] == 20
    assert tr["margin"] == 10.0 and tr["lr"] == 3e-3 and tr["batch_size"] == 4
    # the weights are the last epoch's: the same as in the Lightning checkpoint
    ck = torch.load(run / "checkpoints" / "last.ckpt", map_location="cpu", weights_only=False)
    for k, v in ev.audio.state_dict().items():
        torch.testing.assert_close(v, ck["state_dict"][f"audio.{k}"], rtol=0, atol=0)
    assert ev.audio.audio_std.min() > 0 and not torch.equal(ev.audio.audio_mean, torch.zeros(44))
    # a second load gives the same embeddings
    _, batch = pool_batch(cfg)
    torch.testing.assert_close(load_evaluator(path).encode_motion(batch["motion"]), ev.encode_motion(batch["motion"]))
    info = json.loads((run / "run.json").read_text())
    assert info["protocol"] == "mospa" and info["dataset_fingerprint"] == dm.fingerprint


def test_check_compatible_refuses_other_features_and_other_data(trained, sam, tmp_path):
    cfg, _, path = trained
    ev = load_evaluator(path)
    assert check_compatible(ev, SAMDataModule(cfg.data, cfg.body)) is ev
    other_parts = compose([*TINY, f"data.root={sam}", "data.feature_parts=[mfcc]"])
    with pytest.raises(EvaluatorError, match=r"feature parts.*\['mfcc', 'rms', 'active'\].*\['mfcc'\]") as e:
        check_compatible(ev, SAMDataModule(other_parts.data, other_parts.body))
    msg = str(e.value)
    assert "audio feature width" in msg and "mospa train-evaluator" in msg and "evaluator.path" in msg
    assert "fingerprint" not in msg
    other = tmp_path / "other"
    write_fake_sam(other, n_train=3, n_val=1, n_test=1, seconds=8.5, sr=16000, seed=1)
    oc = compose([*TINY, f"data.root={other}"])
    with pytest.raises(EvaluatorError, match="dataset fingerprint") as e:
        check_compatible(ev, SAMDataModule(oc.data, oc.body))
    assert f"data.root={other}" in str(e.value) and "feature parts" not in str(e.value)
    with pytest.raises(EvaluatorError, match="recipe version"):
        check_compatible(ev, {**ev.meta, "recipe_version": "mospa-audio-1136-v0"})
    # the same parts in another order are the same features
    assert check_compatible(ev, {**ev.meta, "feature_parts": ["active", "mfcc", "rms"]}) is ev
    # the causal recipe is other features; an evaluator recorded before the option is the default's
    assert ev.meta["causal_features"] is False
    causal = compose([*TINY, f"data.root={sam}", "data.features.causal=true"])
    with pytest.raises(EvaluatorError, match=r"causal feature recipe \(data.features.causal\): evaluator False, data True"):
        check_compatible(ev, SAMDataModule(causal.data, causal.body))
    old = {k: v for k, v in ev.meta.items() if k != "causal_features"}
    assert check_compatible(old, ev.meta) == old


def test_front_is_frozen_after_the_reconstruction_epochs(sam, tmp_path):
    snaps = {}

    class Snap(L.Callback):
        def on_train_start(self, trainer, pl_module):
            snaps["start"] = {k: v.clone() for k, v in pl_module.state_dict().items()}

        def on_train_epoch_end(self, trainer, pl_module):
            snaps[trainer.current_epoch] = {k: v.clone() for k, v in pl_module.state_dict().items()}
            snaps[f"mode{trainer.current_epoch}"] = pl_module.motion.transformer.training

    train_evaluator(tiny_cfg(sam, tmp_path / "run", "evaluator.max_epochs=3", "evaluator.recon_epochs=1"),
                    callbacks=[Snap()])
    changed = lambda a, b, prefix: any(  # noqa: E731
        not torch.equal(snaps[a][k], snaps[b][k]) for k in snaps[a] if k.startswith(prefix))
    for front in ("motion.proj.", "motion.transformer.", "motion.decoder."):
        assert changed("start", 0, front), front  # trained during the reconstruction epoch
        assert not changed(0, 2, front), front  # frozen afterwards
    for trains in ("motion.gru.", "audio.gru.", "audio.proj."):
        assert changed(0, 2, trains), trains
    assert snaps["mode0"] and not snaps["mode1"] and not snaps["mode2"]  # frozen parts run in eval mode


def test_release_protocol_trains_on_test_too_through_the_cli(sam, tmp_path, capsys):
    from mospa.cli import main

    run = tmp_path / "run"
    over = [*TINY, f"data.root={sam}", f"run.dir={run}", "evaluator.protocol=release", "evaluator.max_epochs=1",
            "logger.wandb.enabled=true"]
    with pytest.warns(UserWarning, match=r"train \+ val \+ test"):
        assert main(["train-evaluator", *over]) == 0
    assert str(run / "evaluator.ckpt") in capsys.readouterr().out
    with pytest.warns(UserWarning, match="biased"):
        ev = load_evaluator(run / "evaluator.ckpt")
    assert ev.protocol == "release"
    assert ev.meta["encoder"]["recon_decoder"] == "transformer"  # the release's decoder, rebuilt on load
    assert isinstance(ev.motion.decoder, TransformerReconDecoder)
    tr = ev.meta["training"]
    assert tr["splits"] == ["train", "val", "test"] and tr["train_windows"] == 10
    assert tr["windows"] == {"train": 6, "val": 2, "test": 2}
    assert list((run / "wandb").glob("offline-run-*"))


def test_holdout_is_whole_sequences_and_seeded(sam):
    from mospa.evaluation.evaluator.train import pool_datasets

    cfg = compose([*TINY, f"data.root={sam}", "data.stride=5"])  # several overlapping windows per sequence
    dm = SAMDataModule(cfg.data, cfg.body)
    dm.setup()
    tr, ho, info = pool_datasets(dm.datasets, ("train", "val"), 0.25, seed=3)
    again = pool_datasets(dm.datasets, ("train", "val"), 0.25, seed=3)[2]
    assert info["holdout_sequences"] == again["holdout_sequences"]
    assert len(info["holdout_sequences"]) == 2 and len(tr) + len(ho) == sum(info["windows"].values())
    ids = lambda ds: {ds[i]["id"] for i in range(len(ds))}  # noqa: E731
    assert ids(tr).isdisjoint(ids(ho)) and len(ho) >= 2


def test_errors_name_the_fix(trained, sam, tmp_path):
    cfg, run, path = trained
    with pytest.raises(TrainingError, match="mospa, release"):
        train_evaluator(tiny_cfg(sam, tmp_path / "r", "evaluator.protocol=paper"))
    with pytest.raises(TrainingError, match="encoder"):
        train_evaluator(tiny_cfg(sam, run, "train.resume=last", "evaluator.gru_hidden=32"))
    with pytest.raises(EvaluatorError, match="does not exist.*mospa train-evaluator"):
        load_evaluator(tmp_path / "nope.ckpt")
    with pytest.raises(EvaluatorError, match="not a mospa evaluator"):
        load_evaluator(run / "checkpoints" / "last.ckpt")
