"""Validated configuration of the softarm service (see ``config/default.yaml``)."""

from .load import config_from_dict, dump_config, load_config, with_overrides
from .model import Config
from .schema import ConfigError

__all__ = ["Config", "ConfigError", "config_from_dict", "dump_config", "load_config", "with_overrides"]
