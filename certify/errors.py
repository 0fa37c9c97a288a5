"""Exceptions raised by certify.

Every error a user can cause subclasses a builtin (python-control style), so
``except ValueError`` keeps working, and carries enough context (file, table,
field) to say what to fix.  The CLI turns any :class:`CertifyError` into a
message on stderr and exit code 2.
"""

from __future__ import annotations

__all__ = ["CertifyError", "ModelError", "ProofFileError", "ResourceError", "UsageError"]


class CertifyError(Exception):
    """Base class of every error certify raises on purpose."""


class ModelError(CertifyError, ValueError):
    """A model (file or Python API) is malformed.

    ``where`` is a human-readable location such as
    ``models/x.toml: [[lyapunov]] #1 field V1``.
    """

    def __init__(self, message: str, where: str | None = None):
        self.where = where
        self.reason = message
        super().__init__(f"{where}: {message}" if where else message)


class UsageError(CertifyError, ValueError):
    """A command or function was called with bad arguments."""


class ProofFileError(CertifyError, ValueError):
    """A proof file is malformed (not: a proof that fails to check)."""


class ResourceError(CertifyError, RuntimeError):
    """The machine ran out of what a command needs (memory; a worker process was killed)."""
