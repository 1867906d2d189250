"""Error types shared by the whole package.

`UserError` is the one exception the CLI turns into a one-line message and exit code 2: raise it
for anything the user can fix (bad path, bad value, incompatible checkpoint). Everything else is an
internal error (exit code 1).
"""

from __future__ import annotations


class UserError(Exception):
    """Bad input or usage. The message must say what is wrong, where, and what to do."""


class NonFiniteError(UserError):
    """Non-finite values (NaN / inf) found where finite numbers are required."""
