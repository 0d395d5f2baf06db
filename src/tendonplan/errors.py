"""Exceptions of tendonplan. User errors carry exit code 2 and a message that says what is right."""


class TendonplanError(Exception):
    """Base class of every error tendonplan raises on purpose."""

    exit_code = 1


class UserInputError(TendonplanError):
    """Bad input from the user: a file, a key, a value or an argument; the message names it."""

    exit_code = 2


class ConfigError(UserInputError):
    """A TOML or parameter file is malformed, has unknown keys or values out of range."""


class RobotModelError(UserInputError):
    """A robot description (URDF, routing file) cannot be used as given."""
