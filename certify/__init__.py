"""certify: check safety and stability certificates for interconnected time-delay systems.

Follows Pan, Ren and Sun, "Multiple Control Functionals for Interconnected
Time-Delay Systems" (``shared/paper.tex``); ``DESIGN.md`` says how certify reads it.
"""

from __future__ import annotations

from certify.errors import CertifyError, ModelError, ProofFileError, UsageError

__version__ = "0.1.0"

__all__ = ["CertifyError", "ModelError", "ProofFileError", "UsageError", "__version__"]
