"""The one error type for bad user input (flags, config, files), shown as a single clear line."""


class ConfigError(ValueError):
    """A user-supplied value is wrong; the message names the field and the value."""
