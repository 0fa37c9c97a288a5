"""Benchmark: interval branch-and-bound cover size and speed (certify.prove.interval).

For each problem, runs the prover in four configurations and prints boxes processed,
leaves, wall time, boxes/second and the time to re-verify the proof.  The baseline is
the plain method (natural interval extension, widest-side bisection); the other rows are
the mean-value (centred) form and the smear split rule, measured in the same run.

    python benchmarks/interval.py            # all problems
    python benchmarks/interval.py --quick    # 2-D problems only
"""

from __future__ import annotations

import argparse
import sys
import time
from fractions import Fraction as F
from pathlib import Path

import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from certify.prove.interval import (
    ExcludedBall,
    prove_positive,
    verify_interval,
)


def problems(quick: bool):
    x, y = sp.symbols("x y", real=True)
    out = [
        ("2-D quadratic form minus ball r=1/10 (max-norm)",
         x**2 + y**2 - x * y, {x: (-1, 1), y: (-1, 1)},
         dict(exclude_ball=ExcludedBall({x: 0, y: 0}, F(1, 10)))),
        ("2-D reciprocal barrier 1/h, h=|p-(1,2)|²-1/4, minus disc r=3/5",
         1 / ((x - 1) ** 2 + (y - 2) ** 2 - sp.Rational(1, 4)), {x: (-1, 3), y: (0, 4)},
         dict(exclude_ball=ExcludedBall({x: 1, y: 2}, F(3, 5), norm="2"))),
        ("2-D trig cos x + cos y + cos(x+y) + 31/20 on [-3,3]² (min 1/20 at ±2π/3)",
         sp.cos(x) + sp.cos(y) + sp.cos(x + y) + sp.Rational(31, 20),
         {x: (-3, 3), y: (-3, 3)}, {}),
    ]
    if not quick:
        xs = sp.symbols("x1:7", real=True)
        quad = sum(v**2 for v in xs) - sp.Rational(1, 2) * sum(
            xs[i] * xs[i + 1] for i in range(5))
        out.append(("6-D chain quadratic minus ball r=1/2 (max-norm)",
                    quad, {v: (-1, 1) for v in xs},
                    dict(exclude_ball=ExcludedBall({v: 0 for v in xs}, F(1, 2)))))
        # each bracket has minimum -3/2 at x_i = x_i+1 = 2π/3, all attained together
        trig6 = sum(sp.cos(xs[i]) + sp.cos(xs[i + 1]) + sp.cos(xs[i] + xs[i + 1])
                    for i in range(5)) + 9
        out.append(("6-D trig Σ_i [cos x_i + cos x_i+1 + cos(x_i+x_i+1)] + 9 on [1,3]^6 "
                    "(min 3/2), budget 40000 boxes",
                    trig6, {v: (1, 3) for v in xs}, dict(max_boxes=40_000)))
    return out


CONFIGS = [
    ("natural + widest (baseline)", dict(centered=False, split="widest")),
    ("centred + widest", dict(centered=True, split="widest")),
    ("centred + smear", dict(centered=True, split="smear")),
    ("natural + smear", dict(centered=False, split="smear")),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--max-boxes", type=int, default=200_000)
    args = ap.parse_args()
    print(f"{'configuration':30} {'verdict':12} {'boxes':>8} {'leaves':>8} {'excl':>6} "
          f"{'time s':>8} {'boxes/s':>9} {'verify s':>9}")
    for title, expr, box, kw in problems(args.quick):
        print(f"\n== {title}")
        for name, cfg in CONFIGS:
            t0 = time.perf_counter()
            opts = {"max_boxes": args.max_boxes, **kw, **cfg}
            proof = prove_positive(expr, box, **opts)
            dt = time.perf_counter() - t0
            st = proof.stats
            leaves = st["leaves_certified"] + st["leaves_excluded"]
            vt = float("nan")
            if proof.proved:
                t1 = time.perf_counter()
                ok, why = verify_interval(proof.to_json(), expr, list(box))
                vt = time.perf_counter() - t1
                if not ok:
                    raise SystemExit(f"verification failed: {why}")
            print(f"{name:30} {proof.verdict:12} {st['boxes_processed']:8d} {leaves:8d} "
                  f"{st['leaves_excluded']:6d} {dt:8.3f} {st['boxes_processed'] / dt:9.0f} "
                  f"{vt:9.3f}")


if __name__ == "__main__":
    main()
