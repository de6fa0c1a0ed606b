"""zenfleet: a Zenoh-networked distributed fleet emulator for multi-robot research."""

__version__ = "0.1.0"
