"""Compose a run's configuration from ``configs/`` and command-line overrides.

Layers, later wins:

1. the typed schema's defaults (:mod:`mospa.config.schema`);
2. ``configs/config.yaml``: its ``defaults`` list picks one file per group;
3. each chosen group file ``configs/<group>/<name>.yaml`` (placed under ``<group>``);
4. the chosen ``configs/experiment/<name>.yaml``, a small override of the whole tree whose own
   ``defaults`` list may pick other group files; an ordinary group file may also carry a
   ``defaults`` list (``configs/model/edge.yaml`` picks ``loss: edge``, ``diffusion: edge``,
   ``optim: edge``): its picks beat the experiment's and lose to the command line's;
5. the chosen ``configs/ablation/<name>.yaml``: like an experiment, merged at the root (after it),
   one row of the paper's ablation tables as a small change of the experiment;
6. ``key=value`` overrides from the command line (``group=name`` picks a group file).

Every layer is merged onto the structured schema, so an unknown key or a wrongly typed
value fails here, naming the key, where it came from and what would have been valid.
"""

from __future__ import annotations

import difflib
import os
import tempfile
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence, get_type_hints

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException, ValidationError

from mospa.config.schema import RootConfig

# Groups whose files override the whole tree (merged at the root, in this order, after every
# other group file) rather than sitting under their group's key.
ROOT_GROUPS = ("experiment", "ablation")


class ConfigError(ValueError):
    """A configuration problem, phrased for the user."""


def config_dir() -> Path:
    """The folder holding ``config.yaml`` and the group folders."""
    env = os.environ.get("MOSPA_CONFIG_DIR")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "configs"


def _schema_keys(cls: type, prefix: str = "") -> list[str]:
    out = []
    hints = get_type_hints(cls)
    for f in fields(cls):
        key = f"{prefix}{f.name}"
        out.append(key)
        t = hints[f.name]
        if is_dataclass(t):
            out.extend(_schema_keys(t, key + "."))
    return out


def _field_type(dotted: str) -> Any:
    cls: Any = RootConfig
    t: Any = None
    for part in dotted.split("."):
        if not is_dataclass(cls):
            return None
        hints = get_type_hints(cls)
        if part not in hints:
            return None
        t = hints[part]
        cls = t
    return t


def _type_name(t: Any) -> str:
    if t is None:
        return "a different type"
    name = getattr(t, "__name__", None)
    return name if name and not str(t).startswith("typing.") else str(t).replace("typing.", "")


def _merge(base: DictConfig, layer: Any, source: str) -> DictConfig:
    try:
        return OmegaConf.merge(base, layer)  # type: ignore[return-value]
    except ConfigKeyError as e:
        key = e.full_key or str(e.key)
        valid = _schema_keys(RootConfig)
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        siblings = [k for k in valid if (k.rsplit(".", 1)[0] if "." in k else "") == parent]
        near = difflib.get_close_matches(key, valid, n=3, cutoff=0.5)
        hint = f" Did you mean: {', '.join(near)}?" if near else ""
        raise ConfigError(
            f"unknown config key '{key}' (from {source}).{hint} "
            f"Valid keys here: {', '.join(sorted(siblings)) or '(none)'}"
        ) from None
    except ValidationError as e:
        key = e.full_key or str(e.key)
        raise ConfigError(
            f"config key '{key}' (from {source}) expects {_type_name(_field_type(key))}; "
            f"got {_value_of(layer, key)!r}"
        ) from None
    except OmegaConfBaseException as e:  # pragma: no cover - other OmegaConf errors
        raise ConfigError(f"invalid configuration from {source}: {e}") from None


def _value_of(layer: Any, key: str) -> Any:
    try:
        node = OmegaConf.create(layer) if not isinstance(layer, DictConfig) else layer
        return OmegaConf.select(node, key, throw_on_missing=False)
    except Exception:  # pragma: no cover
        return "?"


def _load_yaml(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    except Exception as e:
        raise ConfigError(f"cannot parse {path}: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path} must hold a mapping at the top level")
    return data


def _defaults_list(data: dict, path: Path) -> list[tuple[str, str | None]]:
    out = []
    for item in data.pop("defaults", []) or []:
        if not isinstance(item, dict) or len(item) != 1:
            raise ConfigError(f"{path}: each 'defaults' entry must be 'group: name', got {item!r}")
        (g, n), = item.items()
        out.append((str(g), None if n is None else str(n)))
    return out


def groups(root: Path | None = None) -> dict[str, list[str]]:
    """Every config group and the names of its files."""
    root = root or config_dir()
    return {
        d.name: sorted(p.stem for p in d.glob("*.yaml"))
        for d in sorted(root.iterdir())
        if d.is_dir()
    }


def _split_overrides(overrides: Iterable[str], known_groups: dict[str, list[str]]):
    choices: dict[str, str | None] = {}
    dotlist: list[str] = []
    for tok in overrides:
        if "=" not in tok:
            raise ConfigError(f"override '{tok}' is not of the form key=value")
        key, value = tok.split("=", 1)
        if not key:
            raise ConfigError(f"override '{tok}' has an empty key")
        if "." not in key and key in known_groups:
            if value in ("null", "none", ""):
                choices[key] = None
            elif value not in known_groups[key]:
                near = difflib.get_close_matches(value, known_groups[key], n=3, cutoff=0.4)
                raise ConfigError(
                    f"no '{value}' in config group '{key}' (configs/{key}/). "
                    f"Choose one of: {', '.join(known_groups[key])}"
                    + (f". Did you mean: {', '.join(near)}?" if near else "")
                )
            else:
                choices[key] = value
        else:
            dotlist.append(tok)
    return choices, dotlist


def compose(overrides: Sequence[str] = (), root: Path | None = None) -> DictConfig:
    """Build the validated configuration for the given ``key=value`` overrides."""
    root = Path(root) if root else config_dir()
    top_path = root / "config.yaml"
    top = _load_yaml(top_path)
    defaults = _defaults_list(top, top_path)
    known = groups(root)
    cli_choices, dotlist = _split_overrides(overrides, known)

    choices: dict[str, str | None] = dict(defaults)
    choices.update({k: v for k, v in cli_choices.items() if k in ROOT_GROUPS})
    root_layers: list[tuple[Path, dict]] = []
    for rg in ROOT_GROUPS:
        if not choices.get(rg):
            continue
        path = root / rg / f"{choices[rg]}.yaml"
        body = _load_yaml(path)
        for g, n in _defaults_list(body, path):
            if g in ROOT_GROUPS:
                raise ConfigError(f"{path}: 'defaults' cannot pick '{g}' (only ordinary groups)")
            choices[g] = n
        root_layers.append((path, body))
    choices.update(cli_choices)
    # A chosen group file may pick other groups through its own 'defaults' list (a model file
    # brings its loss, diffusion and optim recipe): those picks beat the experiment's, and
    # lose to the command line's. One level only: files picked this way do not pick again.
    bodies: dict[str, tuple[Path, dict]] = {}
    picked: dict[str, str | None] = {}
    for group, name in list(choices.items()):
        if group in ROOT_GROUPS or name is None or group not in known:
            continue
        path = root / group / f"{name}.yaml"
        body = _load_yaml(path)
        for g, n in _defaults_list(body, path):
            if g in ROOT_GROUPS or g == group:
                raise ConfigError(f"{path}: 'defaults' cannot pick '{g}' (only other ordinary groups)")
            if g not in known:
                raise ConfigError(f"{path}: 'defaults' names group '{g}', but configs/{g}/ does not exist")
            if g not in cli_choices:
                picked[g] = n
        bodies[group] = (path, body)
    choices.update(picked)

    cfg: DictConfig = OmegaConf.structured(RootConfig)
    cfg = _merge(cfg, top, str(top_path))
    for group, name in choices.items():
        if group in ROOT_GROUPS or name is None:
            continue
        if group not in known:
            raise ConfigError(f"{top_path}: 'defaults' names group '{group}', but configs/{group}/ does not exist")
        path = root / group / f"{name}.yaml"
        if group in bodies and bodies[group][0] == path:
            body = bodies[group][1]
        else:
            body = _load_yaml(path)
            if _defaults_list(body, path):
                raise ConfigError(
                    f"{path}: its 'defaults' list is ignored when another group file picks it; "
                    f"choose it on the command line ({group}={name}) or drop its defaults"
                )
        cfg = _merge(cfg, {group: body}, str(path))
    for path, body in root_layers:
        cfg = _merge(cfg, body, str(path))
    for tok in dotlist:
        try:
            layer = OmegaConf.from_dotlist([tok])
        except Exception as e:
            raise ConfigError(f"cannot parse override '{tok}': {e}") from None
        cfg = _merge(cfg, layer, f"command line '{tok}'")
    cfg.choices = {k: ("null" if v is None else v) for k, v in choices.items()}
    try:
        OmegaConf.resolve(cfg)
    except OmegaConfBaseException as e:
        raise ConfigError(f"cannot resolve interpolation: {e}") from None
    return cfg


def to_yaml(cfg: DictConfig) -> str:
    return OmegaConf.to_yaml(cfg, resolve=True)


def save_config(cfg: DictConfig, path: str | os.PathLike) -> Path:
    """Write the resolved config atomically.

    ``path`` may be a folder (the file is ``config.yaml`` inside it) or a file name.
    """
    path = Path(path)
    if path.suffix not in (".yaml", ".yml"):
        path.mkdir(parents=True, exist_ok=True)
        path = path / "config.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(to_yaml(cfg))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def config_beside(output: str | os.PathLike) -> Path:
    """Where the resolved config of a command that writes the file ``output`` goes."""
    output = Path(output)
    return output.with_name(output.stem + ".config.yaml")
