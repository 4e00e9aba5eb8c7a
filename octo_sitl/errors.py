"""Errors that reach the user as one clear line."""


class ConfigError(ValueError):
    """A configuration file or option is invalid; the message names the file and the key."""
