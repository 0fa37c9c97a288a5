"""Condition evaluations per second on models/scalar_delay.toml (issue 3).

Prints, in one run, the rate of (i) the baseline: compiled a_i, b_i alone on precomputed
features, (ii) full history evaluation (features by Gauss–Legendre quadrature + a_i, b_i),
(iii) each condition's margin as checked, and the wall time of each condition's check.
Target: ≥ 10⁶ history evaluations/s for a_i and b_i on 2 cores.
What limits it (measured 2 cores): the compiled a_i, b_i run at ~2·10⁷/s; the whole
history evaluation runs at ~1.4·10⁵/s because the integral feature costs 16 pieces × 6
Gauss nodes of integrand evaluations per history (core ``evaluate_features``).
Run: python benchmarks/check.py [--batch N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from certify.conditions.base import CheckSettings
from certify.conditions.lyapunov import DecreaseCondition, DSCPCondition
from certify.conditions.registry import conditions_for
from certify.model.loader import load_model
from certify.numeric.compile import evaluator
from certify.numeric.history import evaluate_features, sample_histories


def rate(fn, n, reps=5) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return n * reps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=200_000)
    n = ap.parse_args().batch
    m = load_model(Path(__file__).resolve().parents[1] / "models" / "scalar_delay.toml",
                   overrides={"k": 1, "r": 0.1})
    h = sample_histories(m, n, np.random.default_rng(0))
    ev = evaluator(m, ["a[s1]", "b[s1]"])
    F = evaluate_features(m, h, list(ev.features))
    print(f"scalar_delay (k=1, r=0.1), batch {n}, {h.edges.size - 1} pieces, 6 Gauss nodes")
    print(f"  baseline  a_i,b_i on precomputed features : {rate(lambda: ev(F), n):12.3e} /s")
    print(f"  features (quadrature) + a_i,b_i           : "
          f"{rate(lambda: ev(evaluate_features(m, h, list(ev.features))), n):12.3e} /s")
    dec = DecreaseCondition(m, "s1")
    print(f"  mclf.decrease margin (no projection)      : {rate(lambda: dec.evaluate(h), n):12.3e} /s")
    ds = DSCPCondition(m, "s1")
    st = CheckSettings()
    print(f"  dscp effort r_i                           : {rate(lambda: ds.effort(h, st), n):12.3e} /s")
    st = CheckSettings(samples=20_000)
    for c in conditions_for(m):
        t = time.perf_counter()
        r = c.check(st)
        print(f"  check {c.id:<20} {r.status:<12} {r.samples:>7} samples  {time.perf_counter() - t:6.2f} s")


if __name__ == "__main__":
    main()
