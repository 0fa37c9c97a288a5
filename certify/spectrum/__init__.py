"""Characteristic roots of the linearization at the equilibrium, and certified instability.

* :mod:`~certify.spectrum.linearize` — the model's linearization (A0, {τ_k, A_k}, kernels);
* :mod:`~certify.spectrum.roots` — rightmost roots (Breda–Maset–Vermiglio + Newton);
* :mod:`~certify.spectrum.enclose` — arb enclosures (Krawczyk) and ``unstable_root``
  certificates, re-checked by :func:`verify_unstable_root`;
* :mod:`~certify.spectrum.margin` — the certified unstable end of a parameter range.
"""

from certify.spectrum.analysis import SpectrumResult, analyze
from certify.spectrum.enclose import (
    SCHEMA,
    check_unstable_root,
    stability_verdict,
    unstable_root_certificate,
    verify_unstable_root,
)
from certify.spectrum.linearize import CharacteristicData, Kernel, characteristic_data, linearize
from certify.spectrum.margin import Crossing, MarginResult, margin
from certify.spectrum.roots import Root, rightmost_roots

__all__ = [
    "SCHEMA",
    "CharacteristicData",
    "Crossing",
    "Kernel",
    "MarginResult",
    "Root",
    "SpectrumResult",
    "analyze",
    "characteristic_data",
    "check_unstable_root",
    "linearize",
    "margin",
    "rightmost_roots",
    "stability_verdict",
    "unstable_root_certificate",
    "verify_unstable_root",
]
