"""Errors the appliance reports to its user as one clear message (no traceback)."""


class ApplianceError(Exception):
    """Base class: the CLI prints ``error: <message>`` and exits with status 2."""


class ConfigError(ApplianceError):
    """A malformed or invalid configuration; the message names the key."""


class ModelError(ApplianceError):
    """A model file is missing or has the wrong inputs/outputs; the message names the path."""


class SourceError(ApplianceError):
    """A video, image folder or camera cannot be opened or read."""
