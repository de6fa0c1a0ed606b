"""Typed configuration: frozen dataclass schema, TOML presets, dotted overrides, validation naming the key."""

from zenfleet.config.errors import ConfigError
from zenfleet.config.loader import (
    apply_override,
    config_from_dict,
    config_to_dict,
    dumps_toml,
    load_config,
    save_config,
)
from zenfleet.config.schema import (
    PALETTE,
    ArenaConfig,
    BoxConfig,
    BoxDetectorConfig,
    CommConfig,
    Config,
    FaultsConfig,
    FleetConfig,
    GoalZoneConfig,
    ImuConfig,
    LidarConfig,
    MappingConfig,
    ObstacleConfig,
    OdometryConfig,
    PolicyConfig,
    Rect,
    RobotConfig,
    ScoreConfig,
    TopologyConfig,
    TrainConfig,
    VizConfig,
    WorldConfig,
)


def validated(cfg: Config) -> Config:
    """Check a config built in code exactly as a loaded one is checked (raises ConfigError)."""
    return config_from_dict(config_to_dict(cfg))


__all__ = [
    "PALETTE", "ArenaConfig", "BoxConfig", "BoxDetectorConfig", "CommConfig", "Config", "ConfigError",
    "FaultsConfig", "FleetConfig", "GoalZoneConfig", "ImuConfig", "LidarConfig", "MappingConfig", "ObstacleConfig",
    "OdometryConfig", "PolicyConfig", "Rect", "RobotConfig", "ScoreConfig", "TopologyConfig", "TrainConfig",
    "VizConfig",
    "WorldConfig", "apply_override",
    "config_from_dict", "config_to_dict", "dumps_toml", "load_config", "save_config", "validated",
]
