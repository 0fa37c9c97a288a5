"""Simulator benchmark: certify's DDE engine vs jitcdde vs ddeint on the robots.

Run: ``python benchmarks/simulate.py [--quick] [--no-100]``.  Everything is measured
in this one run and printed side by side: wall times (jitcdde's compile reported
separately and also included "end to end"), and for each solver the maximum error
over the time grid against a fine reference — not the error at t_final, which the
contracting closed loop makes misleadingly small.

System: paper Section V, eq. (18), under a fixed linear feedback through the inverse
input map (``_robots_reference.py``), t ∈ [0, 20], Δ = τ = 0.5, linear histories.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import _robots_reference as R

from certify.numeric.dde import DDEProblem, SolverSettings, integrate

T_FINAL = 20.0
TT = np.linspace(0.0, T_FINAL, 2001)


def certify_problem(r: R.Robots, x0: np.ndarray, v: np.ndarray) -> DDEProblem:
    """The robots as a DDEProblem: u from the controller on the live history buffer."""
    p = r.p

    def history(th):
        return x0[:, :, None] + v[:, :, None] * th[None, None, :]

    def rhs(t, x, xd, aux, u):
        B = x.shape[0]
        X = x.reshape(B, p, 3)
        f = R.coupling(r, X, xd[0].reshape(B, p, 3))
        return (f + R.input_apply(X[..., 2], u.reshape(B, p, 3))).reshape(B, r.n)

    def control(t, x, xd, aux):
        B = x.shape[0]
        return R.feedback(r, x.reshape(B, p, 3)).reshape(B, r.n), 0

    return DDEProblem(
        n=r.n, rhs=rhs, history=history, delays=(r.tau,), m=r.n, control=control
    )


def run_certify(r, x0, v, h=None):
    t0 = time.perf_counter()
    tr = integrate(certify_problem(r, x0, v), T_FINAL, SolverSettings(h=h))
    out = tr.at(TT)
    wall = time.perf_counter() - t0
    if not tr.ok:
        raise RuntimeError(f"certify run failed: {tr.status}")
    return out, wall, tr


def jitcdde_build(r, tol):
    """Symbolic construction + C compile (timed separately from runs)."""
    from jitcdde import jitcdde

    t0 = time.perf_counter()
    dde = jitcdde(R.jitcdde_equations(r), max_delay=r.tau, verbose=False)
    dde.compile_C(simplify=False, do_cse=False, verbose=False)
    dde.set_integration_parameters(
        atol=tol, rtol=tol, first_step=0.01, max_step=r.tau, min_step=1e-14
    )
    return dde, time.perf_counter() - t0


def jitcdde_run(dde, r, x0, v):
    """One run from the linear history x0 + θ v (exact as two Hermite anchors)."""
    dde.purge_past()
    dde.add_past_point(-r.tau, x0 - r.tau * v, v)
    dde.add_past_point(0.0, x0, v)
    dde.step_on_discontinuities()
    # step_on_discontinuities has already integrated to t = τ: read [0, τ) from its
    # stored anchors (integrate(t) for t < dde.t would *extrapolate* the last step
    # backwards — a 2e-3 error at t = 0, measured)
    t_now = dde.t
    early = TT[TT < t_now]
    first = np.atleast_2d(np.array(dde.get_state().get_state(early), dtype=float))
    with warnings.catch_warnings():
        # from here on a target behind dde.t lies inside the last accepted step (jitcdde
        # steps past sample times): its Hermite interpolant, benign, but it warns
        warnings.simplefilter("ignore")
        rest = [dde.integrate(t) for t in TT[TT >= t_now]]
    return np.concatenate([first, np.array(rest)], axis=0).T  # (n, K)


def ddeint_run(r, x0, v):
    from ddeint import ddeint

    def model(Y, t):
        x = Y(t)[None, :]
        xd = Y(t - r.tau)[None, :]
        return R.closed_loop(r, x, xd)[0]

    def g(t):
        return x0 + t * v

    t0 = time.perf_counter()
    out = ddeint(model, g, TT)
    return out.T, time.perf_counter() - t0


def best_of(fn, repeats):
    best, res = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = fn()
        best = min(best, time.perf_counter() - t0)
    return best, res


def maxerr(a, ref):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(ref))))


def line(name, wall, err, extra=""):
    print(f"  {name:<44s} {wall * 1e3:10.1f} ms   max err {err:9.2e}  {extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="batch of 100, fewer repeats")
    ap.add_argument("--no-100", action="store_true", help="skip the 100-robot case")
    args = ap.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # figures appear as they are measured
    repeats = 2 if args.quick else 5
    nbatch = 100 if args.quick else 1000
    os.environ.setdefault("CC", "gcc")
    print(f"machine: {os.cpu_count()} cores; numpy {np.__version__}; t in [0, {T_FINAL}]")

    r = R.Robots(p=4)
    x0, v = R.initial_histories(r, 1, seed=0)
    h_def = integrate(certify_problem(r, x0, v), 0.5).t[1]

    print("\n== 4 robots, one run (errors: max over 2001 times vs fine reference) ==")
    t0 = time.perf_counter()
    ref, _, _ = run_certify(r, x0, v, h=h_def / 16)
    t_ref = time.perf_counter() - t0
    dde, t_comp = jitcdde_build(r, 1e-11)  # 1e-12: BS3 fails at its min_step
    ref_j = jitcdde_run(dde, r, x0[0], v[0])[None]
    print(f"  reference: certify RK4 h={h_def / 16:.5g} ({t_ref:.2f} s); "
          f"jitcdde at tol 1e-11 differs from it by {maxerr(ref_j, ref):.2e}")

    results = {}
    for h in (h_def, 0.1, 0.01):
        wall, (out, _, tr) = best_of(lambda h=h: run_certify(r, x0, v, h=h), repeats)
        results[h] = (wall, maxerr(out, ref))
        tag = " (default)" if h == h_def else ""
        line(f"certify rk4 h={h:.3g}{tag}", wall, results[h][1], f"{tr.n_rhs_evals} rhs evals")
    wall_ad, (tr_ad) = best_of(
        lambda: integrate(
            certify_problem(r, x0, v), T_FINAL,
            SolverSettings(method="adaptive", rtol=1e-8, atol=1e-10),
        ),
        repeats,
    )
    line("certify adaptive DP5 rtol=1e-8", wall_ad, maxerr(tr_ad.at(TT), ref),
         f"{tr_ad.n_steps} steps")

    dde, t_comp = jitcdde_build(r, 1e-10)
    t_run, out_j = best_of(lambda: jitcdde_run(dde, r, x0[0], v[0]), repeats)
    err_j = maxerr(out_j[None], ref)
    print(f"  jitcdde compile (symbolic + C), tol 1e-10: {t_comp * 1e3:10.1f} ms")
    line("jitcdde run only, tol 1e-10", t_run, err_j)
    line("jitcdde end to end (compile + run)", t_comp + t_run, err_j)
    out_d, t_d = ddeint_run(r, x0[0], v[0])
    line("ddeint (odeint between 2001 output times)", t_d, maxerr(out_d[None], ref))
    w_def, e_def = results[h_def]
    print(f"  ratios: certify default / jitcdde run-only = {w_def / t_run:.1f}x; "
          f"certify h=0.1 / jitcdde run-only = {results[0.1][0] / t_run:.1f}x; "
          f"jitcdde end-to-end / certify default = {(t_comp + t_run) / w_def:.1f}x; "
          f"error at default step {e_def:.1e} (aim <= 1e-6)")

    print(f"\n== 4 robots, batch of {nbatch} initial histories ==")
    X0, V = R.initial_histories(r, nbatch, seed=1)
    t0 = time.perf_counter()
    trb = integrate(certify_problem(r, X0, V), T_FINAL)
    outb = trb.at(TT)
    t_b = time.perf_counter() - t0
    sub = slice(0, 10)
    refb, _, _ = run_certify(r, X0[sub], V[sub], h=h_def / 16)
    eb = maxerr(outb[sub], refb)
    line(f"certify batch (vectorised), {sum(s == 'ok' for s in trb.status)} ok", t_b, eb,
         "(err on 10 members)")
    t0 = time.perf_counter()
    outs = [jitcdde_run(dde, r, X0[b], V[b]) for b in range(nbatch)]
    t_jb = time.perf_counter() - t0
    ej = maxerr(np.stack(outs[:10]), refb)
    line("jitcdde loop over the batch (compiled once)", t_jb, ej, "(err on 10 members)")
    line("jitcdde batch end to end (compile + loop)", t_jb + t_comp, ej)
    print(f"  ratio jitcdde end-to-end / certify batch = {(t_jb + t_comp) / t_b:.1f}x")

    if not args.no_100:
        print("\n== 100 robots, one run ==")
        r100 = R.Robots(p=100)
        x0c, vc = R.initial_histories(r100, 1, seed=2)
        out_c, t_c, _ = run_certify(r100, x0c, vc)
        ref_c, _, _ = run_certify(r100, x0c, vc, h=h_def / 4)
        e_c = maxerr(out_c, ref_c)
        line("certify default step", t_c, e_c, "(ref: certify h/4)")
        with tempfile.TemporaryDirectory():
            d100, t_comp100 = jitcdde_build(r100, 1e-10)
            t0 = time.perf_counter()
            out_j100 = jitcdde_run(d100, r100, x0c[0], vc[0])
            t_run100 = time.perf_counter() - t0
        print(f"  jitcdde compile (symbolic + C):             {t_comp100 * 1e3:10.1f} ms")
        line("jitcdde run only", t_run100, maxerr(out_j100[None], ref_c))
        print(f"  ratio jitcdde end-to-end / certify = {(t_comp100 + t_run100) / t_c:.1f}x")


if __name__ == "__main__":
    main()
