"""Error types of the platform.

Every error a user can cause is a :class:`UserError`: its message is one line that says what
is wrong and how to fix it, and the CLI prints it (no traceback) and exits with code 2.
Anything else that escapes is a bug and exits with code 1.
"""

from __future__ import annotations


class UserError(Exception):
    """Bad input from the user: a config, a flag, a file or an argument. CLI exit code 2."""

    exit_code = 2

    def __init__(self, message: str) -> None:
        # One line: the CLI prints exactly this, so newlines would break the contract.
        super().__init__(" ".join(str(message).split()))


class ConfigError(UserError):
    """A run config, preset or backend profile is malformed or invalid."""


class BackendUnavailable(UserError):
    """A backend cannot run here: a package, a credential or a piece of hardware is missing."""


class FileFormatError(UserError):
    """A file is corrupt, truncated, of an unknown format version, or hostile."""


class ValidationError(UserError, ValueError):
    """An argument has the wrong shape, type or value (e.g. NaN observations, shots <= 0)."""
