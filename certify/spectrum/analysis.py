"""One call for a model's spectrum: linearization, rightmost roots, enclosures, verdict.

What ``certify spectrum`` prints and what a report shows: :func:`analyze` returns a
:class:`SpectrumResult` (or raises :class:`~certify.errors.ModelError` when the model has
no equilibrium with a linearization — a report then leaves the section out and says why).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from certify.model.system import Model
from certify.spectrum.enclose import data_to_json, enclose_root, stability_verdict
from certify.spectrum.linearize import CharacteristicData, linearize
from certify.spectrum.roots import Root, default_N, rightmost_roots

__all__ = ["SpectrumResult", "analyze"]


@dataclass(frozen=True)
class SpectrumResult:
    data: CharacteristicData
    roots: tuple[Root, ...]
    #: per root: its Krawczyk enclosure (the certificate's ``enclosure`` member) or None
    enclosures: tuple[dict[str, Any] | None, ...]
    #: "unstable" (proved: an enclosed root with Re λ > 0), "stable" (numerical evidence
    #: only) or "inconclusive"
    verdict: str
    certificate: dict[str, Any] | None = field(repr=False)
    N: int
    #: how distributed terms are integrated: "closed form", "Gauss–Legendre" or "" (none)
    integrals: str

    def to_json(self) -> dict[str, Any]:
        return {
            "verdict": self.verdict,
            "inputs": self.data.inputs,
            "equilibrium": [str(e) for e in self.data.equilibrium],
            "N": self.N,
            "integrals": self.integrals,
            "roots": [{"re": r.real, "im": r.value.imag, "residual": r.residual,
                       "enclosure": e} for r, e in zip(self.roots, self.enclosures)],
            "certificate": self.certificate,
        }


def analyze(model: Model, *, count: int = 8, N: int | None = None,
            overrides: Mapping[str, float] | None = None) -> SpectrumResult:
    """Linearize ``model`` at x* (open loop), find its ``count`` rightmost roots, enclose each.

    ``overrides``: the ``--set`` values ``model`` was loaded with (stored in a certificate).
    """
    data = linearize(model)
    roots = rightmost_roots(data, count=count, N=N)
    closed = all(k.poly_exp for k in data.kernels)
    ch = data_to_json(data) if closed else None
    encs = tuple(enclose_root(ch, r.value) if ch is not None else None for r in roots)
    verdict, cert = stability_verdict(data, roots, model=model, overrides=overrides)
    integrals = "" if not data.kernels else ("closed form" if closed else "Gauss–Legendre")
    return SpectrumResult(data, tuple(roots), encs, verdict, cert, N or default_N(data), integrals)
