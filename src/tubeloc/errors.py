"""Exception types shared by the library and the CLI.

The CLI maps :class:`ConfigError` (and ``UsageError``) to exit code 2 and every other
:class:`TubelocError` to exit code 1, printing only the one-line message unless ``-v`` is given.
"""

from __future__ import annotations


class TubelocError(Exception):
    """Base class of every error tubeloc raises on purpose (message = one line for the user)."""


class ConfigError(TubelocError, ValueError):
    """A wrong option, config key, method name or value: a usage error (exit code 2)."""


class DataError(TubelocError):
    """Unusable input: missing, unreadable or corrupt files, mismatched sizes (exit code 1)."""


class OutputExistsError(TubelocError):
    """An output file already exists and ``overwrite`` was not given (exit code 1)."""
