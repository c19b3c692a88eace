"""Typed configuration: schema, composition from ``configs/`` and overrides, saving."""

from mospa.config.compose import ConfigError, compose, config_beside, config_dir, groups, save_config, to_yaml

__all__ = ["ConfigError", "compose", "config_beside", "config_dir", "groups", "save_config", "to_yaml"]
