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
