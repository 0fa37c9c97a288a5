"""Simulator benchmark: certify's DDE engine vs jitcdde vs ddeint on the robots.

Run: ``python benchmarks/simulate.py [--quick] [--no-100] [--no-model-file]
[--flag-study] [--model-file-only]``.  Everything is measured in this one run and printed side by side:
wall times (jitcdde's compile reported separately and also included "end to end"),
and for each solver the maximum error over the time grid against a fine reference —
not the error at t_final, which the contracting closed loop makes misleadingly
small.  The issue's aims are checked at the end, each as a ratio of this run (certify's
default run and jitcdde's run-only are timed in turns, best of 15 each, so that the
load of other jobs on shared cores falls on both alike).

System: paper Section V, eq. (18), under a fixed linear feedback through the inverse
input map (``_robots_reference.py``), t ∈ [0, 20], Δ = τ = 0.5, linear histories.
The same robots through certify's model-file path (``models/robots.toml``, its own
controllers) are timed separately, so the cost of that path is visible: each row a fresh
process (its import, load and build printed), its integration timed once and then again
in that process (best wall and best CPU of the repeats); the aims compare the best wall
with the standalone run's best wall, and print the CPU ratio beside it (CPU time is the
figure that other jobs on shared cores distort least).  The ``sontag`` row's aim is judged
against a like-for-like reference: the same Sontag closed loop written by hand in numpy on the
same engine (``_robots_sontag.py``), timed in the same run; its ratio to the linear-feedback run
is printed too, as filed, although that run computes neither the integrals nor eq. (6).

jitcdde is given what a jitcdde user would write for an all-to-all coupling: the
delayed positions as ``helpers`` (computed once per evaluation) with
``automatic_anchor_helpers`` (one search of the past per evaluation), and
``chunk_size=3`` (one robot's three equations per generated C function, so gcc can
share a robot's pairwise distances between its x and y equations; the default 100
lines per function made gcc's register allocation the bottleneck).  Its default
compiler flags (``-O3 -ffast-math -march=native``) are kept: lighter flags did not
compile faster (``--flag-study``).  Written inline, every delayed value is its own
past lookup in the generated C and the 100-robot compile ran for more than 7 minutes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import _robots_reference as R
import _robots_sontag

from certify.numeric.dde import DDEProblem, SolverSettings, integrate

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

T_FINAL = 20.0
TT = np.linspace(0.0, T_FINAL, 2001)
JIT_CHUNK = 3  # one robot (3 equations) per generated C function
LIGHT_FLAGS = ["-std=c11", "-O1", "-ffast-math", "-g0", "-Wno-unknown-pragmas"]


def certify_problem(r: R.Robots, x0: np.ndarray, v: np.ndarray) -> DDEProblem:
    """The robots as a DDEProblem: u from the controller on the live history buffer."""

    def history(th):
        return x0[:, :, None] + v[:, :, None] * th[None, None, :]

    def rhs(t, x, xd, aux, u):
        return R.open_loop_flat(r, x, xd[0], u)

    def control(t, x, xd, aux):
        return R.feedback_flat(r, x), 0

    return DDEProblem(
        n=r.n, rhs=rhs, history=history, delays=(r.tau,), m=r.n, control=control
    )


def run_certify(r, x0, v, h=None):
    """One call from histories to the dense solution on TT: (B, n, 2001), wall, trajectory."""
    t0 = time.perf_counter()
    tr = integrate(certify_problem(r, x0, v), T_FINAL, SolverSettings(h=h))
    out = tr.at(TT)
    wall = time.perf_counter() - t0
    if not tr.ok:
        raise RuntimeError(f"certify run failed: {tr.status}")
    return out, wall, tr


def jitcdde_build(r, tol, *, helpers=True, flags=None, chunk_size=JIT_CHUNK):
    """Symbolic construction + C compile (timed separately from runs)."""
    from jitcdde import jitcdde

    t0 = time.perf_counter()
    f_sym, helper_list = R.jitcdde_equations(r, helpers=helpers)
    dde = jitcdde(f_sym, helpers=helper_list, n=r.n, delays=[r.tau], max_delay=r.tau,
                  automatic_anchor_helpers=helpers, verbose=False)
    dde.compile_C(simplify=False, do_cse=False, chunk_size=chunk_size,
                  extra_compile_args=flags, verbose=False)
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


def best_of_interleaved(fns, repeats):
    """Best wall time of each of ``fns``, run in turns (A B A B …): [(best, result), …].

    For a ratio of two timings on shared cores: a burst of another job's load then
    falls on both alike instead of on whichever happened to be running (timed one
    after the other, the ratio of these ~5 ms and ~40 ms runs swung from 4x to 12x).
    """
    best = [np.inf] * len(fns)
    res = [None] * len(fns)
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter()
            res[k] = fn()
            best[k] = min(best[k], time.perf_counter() - t0)
    return list(zip(best, res))


def maxerr(a, ref):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(ref))))


def line(name, wall, err=None, extra=""):
    e = "" if err is None else f"max err {err:9.2e}"
    print(f"  {name:<50s} {wall * 1e3:10.1f} ms   {e:<17s} {extra}")


def load_text() -> str:
    la = os.getloadavg()
    return f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}"


# the model-file path, each row in a fresh interpreter: import, load, build, integrate
_MODEL_ROW = r"""
import json, sys, time
t0 = time.perf_counter()
from certify.model.loader import load_model
from certify.simulate import simulate
t1 = time.perf_counter()
model = load_model(sys.argv[1])
t2 = time.perf_counter()
kw = json.loads(sys.argv[2])
res = simulate(model, **kw)
t3 = time.perf_counter()
# the integration again (same process, compiled code cached): best wall and CPU of the repeats
import certify.simulate as cs
cpus = []
def timed(*a, _run=cs.integrate, **k):
    c0 = time.thread_time()
    out = _run(*a, **k)
    cpus.append(time.thread_time() - c0)
    return out
cs.integrate = timed
walls = [res.wall_s]
for _ in range(int(sys.argv[3])):
    walls.append(simulate(model, **kw).wall_s)
s = res.summary()
print(json.dumps({"import": t1 - t0, "load": t2 - t1, "simulate": t3 - t2,
                  "integrate": res.wall_s, "integrate_best": min(walls),
                  "integrate_cpu_best": min(cpus) if cpus else None,
                  "steps": s["steps"], "status": s["status"],
                  "safe": s["safe"], "min_h": s["min_h"], "reached": s["reached"],
                  "final_distance": s["final_distance"], "rhs_evals": res.trajectory.n_rhs_evals}))
"""


def model_file_row(label, repeats=5, **kw):
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _MODEL_ROW, os.path.join(ROOT, "models", "robots.toml"),
                           json.dumps(kw), str(repeats)], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": ROOT})
    total = time.perf_counter() - t0
    if proc.returncode != 0:
        print(f"  {label}: FAILED\n{proc.stderr}")
        return None
    d = json.loads(proc.stdout.strip().splitlines()[-1])
    build = d["simulate"] - d["integrate"]
    print(f"  {label}")
    print(f"      process {total:6.2f} s = import {d['import']:.2f} + load {d['load']:.2f} + build "
          f"{build:.2f} (derived terms, compiled evaluators, controller) + integrate "
          f"{d['integrate']:.2f} + exit; {d['steps']} steps, {d['rhs_evals']} rhs evals; "
          f"status {d['status']}")
    if d["integrate_cpu_best"] is not None:
        print(f"      integrated again in the same process: best wall {d['integrate_best']:.3f} s, "
              f"best CPU {d['integrate_cpu_best']:.3f} s")
    dist = ", ".join(f"{k} {v:.3f}" for k, v in d["final_distance"].items())
    print(f"      safe {d['safe']} (min h {d['min_h']:.3g}); final distance {dist}")
    d["process"] = total
    return d


def flag_study(r100, x0c, vc, ref_c):
    """Why the jitcdde settings above: inline vs helpers, chunking and compiler flags."""
    print("\n== jitcdde settings study (--flag-study) ==")
    r20 = R.Robots(p=20)
    x20, v20 = R.initial_histories(r20, 1, seed=2)
    for helpers in (False, True):
        d, tc = jitcdde_build(r20, 1e-10, helpers=helpers, chunk_size=100)
        tr, _ = best_of(lambda d=d: jitcdde_run(d, r20, x20[0], v20[0]), 2)
        print(f"  20 robots, {'helpers' if helpers else 'inline delayed values'}, chunk 100: "
              f"compile {tc:6.1f} s, run {tr * 1e3:7.1f} ms, {d.past_calls} past lookups per evaluation")
    for flags, chunk, name in ((None, 100, "default flags, chunk 100"),
                               (LIGHT_FLAGS, JIT_CHUNK, "-O1, no -march=native, chunk 3"),
                               (["-O0", "-g0", "-Wno-unknown-pragmas"], JIT_CHUNK, "-O0, chunk 3")):
        d, tc = jitcdde_build(r100, 1e-10, flags=flags, chunk_size=chunk)
        t0 = time.perf_counter()
        out = jitcdde_run(d, r100, x0c[0], vc[0])
        tr = time.perf_counter() - t0
        print(f"  100 robots, {name:<32s}: compile {tc:6.1f} s, run {tr:6.2f} s, "
              f"err {maxerr(out[None], ref_c):.1e}   ({load_text()})")


def print_aims(aims, t_start) -> None:
    print(f"\n== aims (this run; {load_text()}; total {time.perf_counter() - t_start:.0f} s) ==")
    for text, _, ok, shown in aims:
        print(f"  [{'MET' if ok else 'NOT MET'}] {text}: {shown}")


def model_file_rows(args, repeats, r, x0, v, h_def, w_def, aims) -> None:
    """The robots through models/robots.toml, each controller a fresh process; their aims."""
    print(f"\n== the same 4 robots through certify's model-file path (models/robots.toml), "
          f"each row a fresh process ({load_text()}) ==")
    print("  (its own controllers, not the linear feedback above; monitors V_i, B_k, h_k and "
          "the four V_i2 integrals recorded at every step)")
    none = model_file_row("controller none (u = 0), t=20, h=0.05, continuous",
                          controller="none", t_final=20.0, step=0.05, sample_period=0)
    sontag = model_file_row("controller sontag (eq. (6), fixed feedback), t=20, h=0.05, "
                            "continuous, not stopped when unsafe",
                            controller="sontag", t_final=20.0, step=0.05, sample_period=0,
                            stop_on_unsafe=False)
    qp = model_file_row("controller qp (the reports' run: model defaults t=25, h=0.01, "
                        "QP every 10 ms, zero-order hold)", repeats=1 if args.quick else 2,
                        controller="qp")
    # the standalone default run's CPU, now (the rows' CPU is compared with it)
    cpu_def = math.inf
    for _ in range(3 * repeats):
        c0 = time.thread_time()
        run_certify(r, x0, v, h=h_def)
        cpu_def = min(cpu_def, time.thread_time() - c0)
    print(f"  standalone certify default run, now: best CPU {cpu_def * 1e3:.1f} ms "
          f"(best wall of the interleaved runs above {w_def * 1e3:.1f} ms)")
    # the like-for-like reference of the sontag row: the same closed loop (4 integrals and
    # eq. (6) at every stage) written by hand in numpy on the same engine (_robots_sontag)
    w_son, cpu_son = math.inf, math.inf
    for _ in range(repeats):
        c0, t0 = time.thread_time(), time.perf_counter()
        _robots_sontag.run(T_FINAL, 0.05)
        w_son = min(w_son, time.perf_counter() - t0)
        cpu_son = min(cpu_son, time.thread_time() - c0)
    print(f"  hand-written numpy Sontag closed loop (benchmarks/_robots_sontag.py), same engine: "
          f"best wall {w_son * 1e3:.1f} ms, best CPU {cpu_son * 1e3:.1f} ms")
    for name, d in (("none", none), ("sontag", sontag)):
        if d:
            ratio = d["integrate_best"] / w_def
            cpu_ratio = d["integrate_cpu_best"] / cpu_def
            print(f"  model-file path ({name}) / standalone certify default run: integrate "
                  f"{d['integrate'] / w_def:.1f}x (first run), {ratio:.1f}x (best wall), "
                  f"{cpu_ratio:.1f}x (best CPU); whole process {d['process'] / w_def:.0f}x")
            text = (f"model-file path ({name}) integrates within 2x of the standalone "
                    "default run (best wall; CPU)")
            if name == "sontag":
                # the linear-feedback run does none of the sontag row's work (four window
                # integrals and eq. (6) at every stage); the aim is judged like for like below
                text = ("as filed, against unlike work: " + text
                        + " -- a fixed linear feedback; judged like for like on the next line")
            aims.append((text, ratio, ratio <= 2.0, f"{ratio:.1f}x; CPU {cpu_ratio:.1f}x"))
    if sontag:
        ratio = sontag["integrate_best"] / w_son
        print(f"  model-file path (sontag) / hand-written Sontag: {ratio:.2f}x (best wall), "
              f"{sontag['integrate_cpu_best'] / cpu_son:.2f}x (best CPU)")
        aims.append(("model-file path (sontag) integrates within 2x of the same closed loop "
                     "written by hand in numpy on the same engine (best wall; CPU)",
                     ratio, ratio <= 2.0,
                     f"{ratio:.2f}x; CPU {sontag['integrate_cpu_best'] / cpu_son:.2f}x"))
    if qp:
        aims.append(("the reports' QP run (2500 steps) integrates in <= 1.5 s (best wall; CPU)",
                     qp["integrate_best"], qp["integrate_best"] <= 1.5,
                     f"{qp['integrate_best']:.2f} s; CPU {qp['integrate_cpu_best']:.2f} s"))



def model_file_main(args, repeats) -> None:
    """``--model-file-only``: the standalone default run (best of 3·repeats) and the rows."""
    print(f"start: {time.strftime('%Y-%m-%d %H:%M:%S')}, {load_text()}; t in [0, {T_FINAL}]; "
          f"Python {platform.python_version()}, numpy {np.__version__}")
    t_start = time.perf_counter()
    r = R.Robots(p=4)
    x0, v = R.initial_histories(r, 1, seed=0)
    h_def = integrate(certify_problem(r, x0, v), 0.5).t[1]
    w_def, _ = best_of(lambda: run_certify(r, x0, v, h=h_def), 3 * repeats)
    line(f"certify rk4 h={h_def:.3g} (default), standalone, best of {3 * repeats}", w_def)
    aims: list = []
    model_file_rows(args, repeats, r, x0, v, h_def, w_def, aims)
    print_aims(aims, t_start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="batch of 100, fewer repeats")
    ap.add_argument("--no-100", action="store_true", help="skip the 100-robot case")
    ap.add_argument("--no-model-file", action="store_true", help="skip the models/robots.toml rows")
    ap.add_argument("--model-file-only", action="store_true",
                    help="only the standalone default run and the models/robots.toml rows "
                         "(no jitcdde or ddeint needed)")
    ap.add_argument("--flag-study", action="store_true",
                    help="also compare jitcdde formulations, chunking and compiler flags (+2-3 min)")
    args = ap.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # figures appear as they are measured
    repeats = 2 if args.quick else 5
    nbatch = 100 if args.quick else 1000
    os.environ.setdefault("CC", "gcc")
    if args.model_file_only:
        model_file_main(args, repeats)
        return
    try:
        import jitcdde
    except ImportError:
        sys.exit("benchmarks/simulate.py compares against jitcdde: pip install -e '.[bench]' first "
                 "(or run --model-file-only)")

    gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    print(f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}; "
          f"Python {platform.python_version()}, numpy {np.__version__}, "
          f"jitcdde {jitcdde.__version__ if hasattr(jitcdde, '__version__') else '?'}, {gcc}")
    print(f"start: {time.strftime('%Y-%m-%d %H:%M:%S')}, {load_text()}; t in [0, {T_FINAL}]")
    t_start = time.perf_counter()
    aims = []

    r = R.Robots(p=4)
    x0, v = R.initial_histories(r, 1, seed=0)
    h_def = integrate(certify_problem(r, x0, v), 0.5).t[1]

    print("\n== 4 robots, one run (errors: max over 2001 times vs fine reference) ==")
    t0 = time.perf_counter()
    ref, _, _ = run_certify(r, x0, v, h=h_def / 16)
    t_ref = time.perf_counter() - t0
    dde, _ = jitcdde_build(r, 1e-11)  # 1e-12: BS3 fails at its min_step
    ref_j = jitcdde_run(dde, r, x0[0], v[0])[None]
    print(f"  reference: certify RK4 h={h_def / 16:.5g} ({t_ref:.2f} s); "
          f"jitcdde at tol 1e-11 differs from it by {maxerr(ref_j, ref):.2e}")

    dde, t_comp = jitcdde_build(r, 1e-10)
    # the ratio of the aims: certify's default run and jitcdde's run, in turns
    (w_def, (out, _, tr_def)), (t_run, out_j) = best_of_interleaved(
        [lambda: run_certify(r, x0, v, h=h_def), lambda: jitcdde_run(dde, r, x0[0], v[0])],
        3 * repeats,
    )
    results = {}
    for h in (h_def, 0.1, 0.01):
        if h == h_def:
            wall, out, tr = w_def, out, tr_def
        else:
            wall, (out, _, tr) = best_of(lambda h=h: run_certify(r, x0, v, h=h), repeats)
        results[h] = (wall, maxerr(out, ref))
        tag = " (default)" if h == h_def else ""
        line(f"certify rk4 h={h:.3g}{tag}", wall, results[h][1], f"{tr.n_rhs_evals} rhs evals")
    wall_ad, tr_ad = best_of(
        lambda: integrate(
            certify_problem(r, x0, v), T_FINAL,
            SolverSettings(method="adaptive", rtol=1e-8, atol=1e-10),
        ),
        repeats,
    )
    line("certify adaptive DP5 rtol=1e-8", wall_ad, maxerr(tr_ad.at(TT), ref),
         f"{tr_ad.n_steps} steps")

    err_j = maxerr(out_j[None], ref)
    line("jitcdde compile (symbolic + C), tol 1e-10", t_comp)
    line("jitcdde run only, tol 1e-10", t_run, err_j)
    line("jitcdde end to end (compile + run)", t_comp + t_run, err_j)
    out_d, t_d = ddeint_run(r, x0[0], v[0])
    line("ddeint (odeint between 2001 output times)", t_d, maxerr(out_d[None], ref))
    w_def, e_def = results[h_def]
    aims.append(("error at the default step (4 robots) <= 1e-6", e_def, e_def <= 1e-6,
                 f"{e_def:.2e}"))
    aims.append(("one run end to end: jitcdde (compile + run) / certify >= 1",
                 (t_comp + t_run) / w_def, (t_comp + t_run) / w_def >= 1,
                 f"{(t_comp + t_run) / w_def:.1f}x"))
    aims.append(("repeated single runs: certify / jitcdde run-only <= 10",
                 w_def / t_run, w_def / t_run <= 10, f"{w_def / t_run:.1f}x"))
    print(f"  ratios: certify default / jitcdde run-only = {w_def / t_run:.1f}x; "
          f"certify h=0.1 / jitcdde run-only = {results[0.1][0] / t_run:.1f}x; "
          f"jitcdde end-to-end / certify default = {(t_comp + t_run) / w_def:.1f}x")

    print(f"\n== 4 robots, batch of {nbatch} initial histories (both: solution on the 2001 times) ==")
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
    rb = (t_jb + t_comp) / t_b
    print(f"  ratio jitcdde end-to-end / certify batch = {rb:.1f}x")
    aims.append((f"batch of {nbatch}: jitcdde end to end / certify >= 1", rb, rb >= 1, f"{rb:.1f}x"))

    if not args.no_100:
        print(f"\n== 100 robots, one run ({load_text()}) ==")
        r100 = R.Robots(p=100)
        x0c, vc = R.initial_histories(r100, 1, seed=2)
        t_c, (out_c, _, tr_c) = best_of(lambda: run_certify(r100, x0c, vc), 3)
        t0 = time.perf_counter()
        ref_c, _, _ = run_certify(r100, x0c, vc, h=h_def / 16)
        t_ref = time.perf_counter() - t0
        e_c = maxerr(out_c, ref_c)
        half, _, _ = run_certify(r100, x0c, vc, h=h_def / 2)
        print(f"  reference: certify RK4 h={h_def / 16:.5g} ({t_ref:.2f} s)")
        line("certify default step", t_c, e_c, f"(h/2: {maxerr(half, ref_c):.1e}; "
             f"{tr_c.n_rhs_evals} rhs evals)")
        d100, t_comp100 = jitcdde_build(r100, 1e-10)
        t0 = time.perf_counter()
        out_j100 = jitcdde_run(d100, r100, x0c[0], vc[0])
        t_run100 = time.perf_counter() - t0
        e_j100 = maxerr(out_j100[None], ref_c)
        line(f"jitcdde compile (helpers, default flags, chunk {JIT_CHUNK})", t_comp100, None,
             f"({load_text()})")
        line("jitcdde run only, tol 1e-10", t_run100, e_j100)
        line("jitcdde end to end (compile + run)", t_comp100 + t_run100, e_j100)
        r100r = (t_comp100 + t_run100) / t_c
        print(f"  ratios: jitcdde end-to-end / certify = {r100r:.1f}x; "
              f"jitcdde run-only / certify = {t_run100 / t_c:.1f}x")
        aims.append(("100 robots: jitcdde end to end / certify >= 1", r100r, r100r >= 1,
                     f"{r100r:.1f}x"))
        e100_aim = e_c <= 1e-6
        print(f"  (at 100 robots the default step's error is {e_c:.1e}: "
              f"{'within' if e100_aim else 'NOT within'} 1e-6 — the scene is 25x larger and faster)")
        if args.flag_study:
            flag_study(r100, x0c, vc, ref_c)

    if not args.no_model_file:
        model_file_rows(args, repeats, r, x0, v, h_def, w_def, aims)

    print_aims(aims, t_start)


if __name__ == "__main__":
    main()
