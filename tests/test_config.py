"""Config composition: groups, experiment overrides, dotlist, and errors that help."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from mospa.config import ConfigError, compose, config_beside, save_config


@pytest.fixture
def cfgdir(tmp_path):
    root = tmp_path / "configs"
    (root / "data").mkdir(parents=True)
    (root / "body").mkdir()
    (root / "experiment").mkdir()
    (root / "config.yaml").write_text("defaults:\n  - data: a\n  - body: default\n  - experiment: null\n")
    (root / "data" / "a.yaml").write_text("batch_size: 4\n")
    (root / "data" / "b.yaml").write_text("batch_size: 8\nwindow: 120\n")
    (root / "body" / "default.yaml").write_text("smplx_model: null\n")
    (root / "experiment" / "big.yaml").write_text("defaults:\n  - data: b\nrun:\n  seed: 7\ndata:\n  stride: 60\n")
    return root


def test_defaults_and_group_choice(cfgdir):
    cfg = compose([], root=cfgdir)
    assert cfg.data.batch_size == 4 and cfg.data.window == 240
    cfg = compose(["data=b"], root=cfgdir)
    assert cfg.data.batch_size == 8 and cfg.data.window == 120
    assert cfg.choices.data == "b"


def test_experiment_picks_groups_and_overrides(cfgdir):
    cfg = compose(["experiment=big"], root=cfgdir)
    assert cfg.data.batch_size == 8  # from the experiment's defaults list
    assert cfg.data.stride == 60 and cfg.run.seed == 7
    # the command line beats the experiment, both for groups and keys
    cfg = compose(["experiment=big", "data=a", "run.seed=3"], root=cfgdir)
    assert cfg.data.batch_size == 4 and cfg.run.seed == 3


def test_unknown_key_names_nearest(cfgdir):
    with pytest.raises(ConfigError) as e:
        compose(["data.batchsize=3"], root=cfgdir)
    msg = str(e.value)
    assert "data.batchsize" in msg and "data.batch_size" in msg and "command line" in msg


def test_unknown_key_in_file_names_file(cfgdir):
    (cfgdir / "data" / "bad.yaml").write_text("strid: 3\n")
    with pytest.raises(ConfigError) as e:
        compose(["data=bad"], root=cfgdir)
    assert "data.strid" in str(e.value) and "bad.yaml" in str(e.value) and "data.stride" in str(e.value)


def test_wrong_type_names_key_and_type(cfgdir):
    with pytest.raises(ConfigError) as e:
        compose(["data.window=long"], root=cfgdir)
    assert "data.window" in str(e.value) and "int" in str(e.value)


def test_unknown_group_member(cfgdir):
    with pytest.raises(ConfigError) as e:
        compose(["data=c"], root=cfgdir)
    assert "configs/data" in str(e.value) and "a, b" in str(e.value)


def test_not_key_value(cfgdir):
    with pytest.raises(ConfigError, match="key=value"):
        compose(["data.window"], root=cfgdir)


def test_save_is_resolved_and_reloadable(cfgdir, tmp_path):
    cfg = compose(["data=b", "run.name=x"], root=cfgdir)
    p = save_config(cfg, tmp_path / "out")
    assert p.name == "config.yaml"
    back = OmegaConf.load(p)
    assert back.data.batch_size == 8 and back.run.name == "x"
    assert config_beside(tmp_path / "f.npy").name == "f.config.yaml"
    assert not list((tmp_path / "out").glob(".*tmp"))


@pytest.mark.slow
def test_repository_configs_compose():
    """Every file of every group in configs/ composes against the schema."""
    from mospa.config import groups

    for group, names in groups().items():
        for name in names:
            cfg = compose([f"{group}={name}"])
            assert cfg.choices[group] == name


def test_config_show_ablation_steps4_trains_at_4_steps(capsys):
    """The paper's 4-step row is a model trained with 4 diffusion steps (the release's
    --diffusion_steps), sampled on that same schedule: no respacing."""
    import yaml

    from mospa.cli import main

    assert main(["config", "show", "ablation=steps4"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["diffusion"]["steps"] == 4 and shown["diffusion"]["sample_steps"] == 4


def test_paper_experiment_is_the_release_protocol():
    """experiment=paper: raw weights (the EMA kept, not used), the last checkpoint scored, and
    checkpoints selected on a validation quantity no loss schedule changes."""
    paper = compose(["experiment=paper"])
    assert paper.optim.use_ema is False and paper.optim.ema_decay == 0.995
    assert paper.run.score_checkpoint == "last"
    assert paper.train.monitor == "val/loss_unweighted"
    assert compose(["experiment=paper", "optim=paper_ema"]).optim.use_ema is True
    # outside experiment=paper mospa's own choices stay: EMA weights, the best checkpoint
    for other in ([], ["experiment=demo"]):
        cfg = compose(other)
        assert cfg.optim.use_ema is True and cfg.run.score_checkpoint == "best"
