"""Validated configuration of the softarm service (see ``config/default.yaml``)."""

from controller.config.load import config_from_dict, dump_config, load_config, with_keys, with_overrides
from controller.config.model import Config
from controller.config.schema import ConfigError

__all__ = ["Config", "ConfigError", "config_from_dict", "dump_config", "load_config", "with_keys",
           "with_overrides"]
