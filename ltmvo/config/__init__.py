"""Configuration: the schema (:mod:`~ltmvo.config.schema`), the presets
(:mod:`~ltmvo.config.presets`, with the deviations from the paper) and reading and writing config
files (:mod:`~ltmvo.config.io`); :mod:`~ltmvo.config.deviations` writes the deviations' tables.

Every run records the :class:`ExperimentConfig` it used (``config.yaml``), and
:func:`load_config` reads it back; :func:`experiment_preset` builds the paper's variants and
ablations at a size.
"""

from ltmvo.config.io import (
    config_from_dict,
    config_yaml,
    load_config,
    merge_config_dicts,
    read_config_dict,
    save_config,
)
from ltmvo.config.presets import (
    DEVIATIONS,
    SIZE_PRESETS,
    VARIANTS,
    Deviation,
    experiment_preset,
    size_preset,
    without_deviations,
)
from ltmvo.config.schema import (
    DATA_SOURCES,
    PROCEDURAL_INIT,
    ConfigError,
    ConfigWarning,
    DataConfig,
    ExperimentConfig,
    LossConfig,
    ModelConfig,
    OptimConfig,
    Schedule,
    SizePreset,
    Stage2Config,
)

__all__ = [
    "ConfigError",
    "ConfigWarning",
    "DATA_SOURCES",
    "PROCEDURAL_INIT",
    "ModelConfig",
    "SizePreset",
    "SIZE_PRESETS",
    "size_preset",
    "DataConfig",
    "LossConfig",
    "Schedule",
    "OptimConfig",
    "Stage2Config",
    "ExperimentConfig",
    "VARIANTS",
    "experiment_preset",
    "Deviation",
    "DEVIATIONS",
    "without_deviations",
    "config_from_dict",
    "config_yaml",
    "save_config",
    "load_config",
    "read_config_dict",
    "merge_config_dicts",
]
