"""Scaling of local checking (issue 9): ring of p = 10², 10³, 10⁴ and streaming memory.

    python benchmarks/scale.py                 # ring p = 100, 1000, 10000 (+ memory sweep)
    python benchmarks/scale.py --ring 100 1000 --samples 128 --memory 1e5 1e6

Each measurement runs in a fresh subprocess, so the peak resident memory
(``resource.getrusage(...).ru_maxrss``) belongs to that run alone.  ``--tracemalloc``
also prints the peak of Python allocations (numpy reports to it), but tracing slows the
allocation-heavy symbolic loading about twofold, so it is off by default for the timings.
``--workers N`` runs the sampling chunks on a dask LocalCluster of N processes on
127.0.0.1 (:func:`certify.conditions.distributed.dask_map`; its start-up is included,
and the RSS is the parent's only).  Wall time is split
into loading (family expansion), ``mclf.decrease`` (derive once, compile once, stream the
samples) and ``mclf.small_gain`` (sparse matrix, :func:`certify.prove.small_gain.solve_small_gain`).
The growth exponent is the least-squares slope of log(time) against log(p).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(kind: str, size: int, samples: int, chunk: int, workers: int, trace: bool) -> None:
    import resource
    import time
    import tracemalloc

    sys.path.insert(0, str(ROOT))
    from certify.conditions import local
    from certify.conditions.base import CheckSettings
    from certify.model.loader import load_model

    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    if kind == "ring":
        model = load_model(ROOT / "models" / "ring.toml", overrides={"p": size})
        settings = CheckSettings(samples=samples, seed=0)
    else:
        model = load_model(ROOT / "models" / "scalar_delay.toml")
        settings = CheckSettings(samples=size, seed=0)
    t1 = time.perf_counter()
    orig = local._small_gain
    sg_time = [0.0]

    def timed(m):
        s = time.perf_counter()
        try:
            return orig(m)
        finally:
            sg_time[0] = time.perf_counter() - s

    local._small_gain = timed
    if workers:
        from certify.conditions.distributed import dask_map

        with dask_map(workers=workers) as mapper:
            res = local.check_family_local(model, settings, chunk=chunk, map_chunks=mapper)
    else:
        res = local.check_family_local(model, settings, chunk=chunk)
    t2 = time.perf_counter()
    peak = tracemalloc.get_traced_memory()[1] if trace else float("nan")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    statuses: dict[str, int] = {}
    for r in res:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    print(json.dumps({"kind": kind, "size": size, "samples": samples, "load_s": t1 - t0,
                      "check_s": t2 - t1, "small_gain_s": sg_time[0], "total_s": t2 - t0,
                      "tracemalloc_peak_mb": peak / 2**20, "rss_peak_mb": rss / 1024,
                      "statuses": statuses}))


def _run(kind: str, size: int, samples: int, chunk: int, workers: int = 0, trace: bool = False) -> dict:
    out = subprocess.run([sys.executable, __file__, "--child", kind, str(size), str(samples), str(chunk),
                          str(workers), str(int(trace))],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _traced(r: dict) -> str:
    v = r["tracemalloc_peak_mb"]
    return "" if math.isnan(v) else f"tracemalloc peak {v:.1f} MB; "


def _slope(xs, ys) -> float:
    lx, ly = [math.log(x) for x in xs], [math.log(y) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ring", type=int, nargs="*", default=[100, 1000, 10000])
    ap.add_argument("--samples", type=int, default=128, help="histories per subsystem (ring)")
    ap.add_argument("--memory", type=float, nargs="*", default=[1e5, 1e6, 1e7],
                    help="sample counts for the scalar-model memory sweep")
    ap.add_argument("--chunk", type=int, default=1 << 16)
    ap.add_argument("--workers", type=int, default=0,
                    help="ring: run the chunks on a dask LocalCluster of N workers (default 0: in-process)")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="also trace Python allocations (slows loading about twofold)")
    ap.add_argument("--child", nargs=6, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kind, size, samples, chunk, workers, trace = args.child
        _child(kind, int(size), int(samples), int(chunk), int(workers), trace == "1")
        return
    rows = []
    where = f"dask LocalCluster, {args.workers} workers" if args.workers else "in-process"
    if args.ring:
        print(f"ring, {args.samples} histories per subsystem, chunks {where}", flush=True)
    for p in args.ring:
        r = _run("ring", p, args.samples, args.chunk, args.workers, args.tracemalloc)
        rows.append(r)
        print(f"ring p={p:>6}: total {r['total_s']:7.2f} s (load {r['load_s']:.2f}, check {r['check_s']:.2f}"
              f" of which small gain {r['small_gain_s']:.2f}); peak RSS {r['rss_peak_mb']:.0f} MB, "
              f"{_traced(r)}{r['statuses']}", flush=True)
    if len(rows) >= 2:
        ps = [r["size"] for r in rows]
        print(f"fitted growth exponent (total time): {_slope(ps, [r['total_s'] for r in rows]):.3f}")
        print(f"fitted growth exponent (without small gain): "
              f"{_slope(ps, [r['total_s'] - r['small_gain_s'] for r in rows]):.3f}")
    mem = []
    for n in args.memory:
        r = _run("scalar", int(n), int(n), args.chunk, 0, args.tracemalloc)
        mem.append(r)
        print(f"scalar samples={int(n):>9}: check {r['check_s']:7.2f} s; peak RSS {r['rss_peak_mb']:.0f} MB, "
              f"{_traced(r)}{r['statuses']}", flush=True)
    if len(mem) >= 2:
        lo, hi = mem[0]["rss_peak_mb"], mem[-1]["rss_peak_mb"]
        print(f"peak RSS from {int(args.memory[0])} to {int(args.memory[-1])} samples: "
              f"{lo:.0f} → {hi:.0f} MB ({100 * (hi - lo) / lo:+.1f}%)")


if __name__ == "__main__":
    main()
