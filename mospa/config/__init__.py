"""Typed configuration: schema, composition from ``configs/`` and overrides, saving, validation.

Part of the data room (tier 1): the schema names the data's feature parts and genres. May
import body and utils.
"""

from mospa.config.compose import ConfigError, compose, config_beside, config_dir, groups, save_config, to_yaml

__all__ = ["ConfigError", "compose", "config_beside", "config_dir", "groups", "save_config", "to_yaml"]
