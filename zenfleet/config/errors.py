"""The one exception a bad configuration raises: it names the offending key."""


class ConfigError(ValueError):
    """A configuration value is missing, unknown, mistyped or out of range; `key` is its dotted path."""

    def __init__(self, key: str, message: str):
        self.key = key
        self.message = message
        super().__init__(f"config error at '{key}': {message}")

    def under(self, prefix: str) -> "ConfigError":
        """The same error with its key placed under `prefix` (a parent table)."""
        if not prefix:
            return self
        return ConfigError(f"{prefix}.{self.key}" if self.key else prefix, self.message)


def require(ok: bool, key: str, message: str) -> None:
    """Raise a ConfigError naming `key` (relative to the table being checked) unless `ok`."""
    if not ok:
        raise ConfigError(key, message)


def require_probability(value: float, key: str) -> None:
    require(0.0 <= value <= 1.0, key, f"must be a probability in [0, 1] (got {value})")


def require_positive(value: float, key: str) -> None:
    require(value > 0, key, f"must be > 0 (got {value})")


def require_non_negative(value: float, key: str) -> None:
    require(value >= 0, key, f"must be >= 0 (got {value})")
