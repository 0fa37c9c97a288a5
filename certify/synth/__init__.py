"""Synthesis of free parameters under which a model's conditions hold (``certify synthesize``).

:func:`synthesize` is counterexample-guided: the checker's falsifier proposes counterexample
histories, an LP over their feature vectors (margins affine in the free parameters,
:mod:`certify.synth.affine`) the next candidate, and :func:`certify.check` has the last word.
Parameters that enter nonlinearly (a weight inside an integral) are searched on an outer grid
by :func:`synthesize_grid`.
"""

from certify.synth.grid import parse_grid, synthesize_grid
from certify.synth.loop import Round, SynthesisResult, synthesize
from certify.synth.problem import FreeParameter, parse_free

__all__ = ["FreeParameter", "Round", "SynthesisResult", "parse_free", "parse_grid", "synthesize",
           "synthesize_grid"]
