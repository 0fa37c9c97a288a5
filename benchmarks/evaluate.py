"""Batched evaluation of a_i and b_i of models/scalar_delay.toml on 10⁵ histories.

Issue 2: "finishes in well under a second".  Prints histories/second for each stage
(sampling, feature evaluation by quadrature — by moments, the integrand being a state
polynomial — compiled evaluation) and end to end, and, in the same run, the baselines:
plain ``sympy.lambdify`` of a_i and b_i without CSE, called once per history in a Python
loop (on 10³ histories, scaled); the quadrature node by node (chunked: today's path for
non-polynomial integrands) and unchunked with 6 nodes (the first core).

    python benchmarks/evaluate.py [--n 100000] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import sympy as sp

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from certify.model.loader import load_model
from certify.numeric.compile import evaluator
from certify.numeric.history import evaluate_features, sample_histories

ROOT = Path(__file__).resolve().parents[1]


def _best(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n = args.n
    model = load_model(ROOT / "models" / "scalar_delay.toml", overrides={"k": 1, "r": 0.1})
    ev = evaluator(model, ["a[s1]", "b[s1]"])
    ev(np.zeros((len(ev.features), 1)))  # compile outside the timings

    t_s, hist = _best(lambda: sample_histories(model, n, np.random.default_rng(args.seed)),
                      args.repeat)
    t_f, F = _best(lambda: evaluate_features(model, hist, ev.features), args.repeat)
    t_e, out = _best(lambda: ev(F), args.repeat)
    total = t_s + t_f + t_e
    assert np.all(np.isfinite(out["a[s1]"])) and out["b[s1]"].shape == (n, 1)

    # Baseline: per-history loop, plain lambdify (no CSE), features from the same
    # quadrature so only the evaluation strategy differs.
    lt = model.derived.lyapunov["s1"]
    syms = list(ev.features)
    fa = sp.lambdify(syms, model.numeric(lt.a), modules="math")
    fb = sp.lambdify(syms, model.numeric(lt.b[0, 0]), modules="math")
    m = min(n, 1000)
    rows = F[:, :m].T.tolist()

    def loop() -> list:
        return [(fa(*r), fb(*r)) for r in rows]

    t_loop, base = _best(loop, args.repeat)
    assert np.allclose([v[0] for v in base], out["a[s1]"][:m])
    t_loop_scaled = t_loop * n / m

    # Baseline for the quadrature: the previous core (6 Gauss nodes on every piece,
    # the whole batch at once) on the same integral feature.
    from certify.numeric import history as H
    from certify.numeric.compile import integrand_function

    integral = next(s for s in syms if isinstance(model.features.feature(s), H.IntegralFeature))
    feat = model.features.feature(integral)
    fq = integrand_function(model, feat.integrand)
    xg, wg = H._gauss(6)
    chunk, H.CHUNK = H.CHUNK, 10**12
    used = [model.states.index(s) for s in fq.states]
    t_q6, q6 = _best(lambda: H._quadrature(fq, hist, float(feat.a), float(feat.b), xg, wg, 1, used),
                     args.repeat)
    H.CHUNK = chunk
    assert np.allclose(q6, F[syms.index(integral)], rtol=1e-12, atol=1e-12)
    # the same Gauss rule node by node, chunked: what evaluate_features does for integrands
    # that are not polynomials in the states (polynomial ones go by moments)
    exact = H._exact_nodes(model, feat.integrand)
    xe, we = H._gauss(6 if exact is None else min(6, exact))
    t_qn, qn = _best(lambda: H._quadrature(fq, hist, float(feat.a), float(feat.b), xe, we, 1, used),
                     args.repeat)
    assert np.allclose(qn, F[syms.index(integral)], rtol=1e-12, atol=1e-12)
    print("model: scalar_delay (k=1, r=0.1: ρ(V) brings in the integral), "
          f"features: {[str(s) for s in syms]}, n = {n}, seed = {args.seed}")
    print(f"{'stage':34s} {'seconds':>9s} {'histories/s':>14s}")
    for label, t in (("sampling (mixed families)", t_s), ("feature evaluation (quadrature)", t_f),
                     ("compiled a, b (lambdify+CSE)", t_e), ("end to end", total)):
        print(f"{label:34s} {t:9.4f} {n / t:14.3e}")
    print(f"{'baseline: per-history loop, a, b':34s} {t_loop_scaled:9.4f} {n / t_loop_scaled:14.3e}"
          f"   (measured on {m}, scaled)")
    print(f"{'baseline quadrature (6 nodes, unchunked)':34s} {t_q6:9.4f} {n / t_q6:14.3e}")
    print(f"{'baseline quadrature (nodes, chunked)':34s} {t_qn:9.4f} {n / t_qn:14.3e}"
          "   (the rule node by node: non-polynomial integrands)")
    print(f"{'baseline end to end (+ sampling, features)':34s} "
          f"{t_s + t_q6 + t_loop_scaled:9.4f}")
    print(f"speed-up: compiled evaluation {t_loop_scaled / t_e:.0f}x over the loop, "
          f"quadrature {t_q6 / t_f:.1f}x over the previous core, {t_qn / t_f:.1f}x over nodes; "
          f"end to end under a second: {total < 1.0}")


if __name__ == "__main__":
    main()
