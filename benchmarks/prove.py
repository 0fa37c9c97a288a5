"""Benchmark: ``certify prove`` and ``certify verify`` time per model in ``models/``.

For each model: load it, run every prover (:func:`certify.prove.prove_model`), serialise
the document, read it back and re-verify it exactly (:func:`certify.prove.verify_proof`),
as ``certify prove MODEL --out F`` followed by ``certify verify F`` does (a family's
conditions proved and verified once per class of identical conditions,
:mod:`certify.prove.classes`).  Prints per model the claims by verdict, the conditions not
attempted, the proved share of the conditions that are not falsified, the classes, and the
wall and CPU times of both steps, with the load average (the machine is shared: compare rows
of one run; CPU time is the figure that does not depend on the other jobs, except through
caches; "prove" includes writing the file and reading it back, as the command does).  The
slowest claims of each model are listed with ``--slowest N``.

    python benchmarks/prove.py                     # every model in models/
    python benchmarks/prove.py models/ring.toml    # some
    python benchmarks/prove.py models/ring.toml --set p=10000   # a family at scale
    python benchmarks/prove.py --out proofs        # and write the files (verified as read back)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout

from certify.model.loader import load_model, parse_overrides  # noqa: E402
from certify.prove import parse_proof, prove_model, read_proof, verify_proof, write_proof  # noqa: E402


def run(path: Path, slowest: int, out: Path | None = None, overrides: dict | None = None) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    model = load_model(path, overrides=overrides or None)
    t_load = time.perf_counter() - t0
    proof = prove_model(model, overrides=overrides, by_class=True)
    if out is not None:
        back = read_proof(write_proof(proof, out / f"{path.stem}.json"))
    else:
        back = parse_proof(json.loads(json.dumps(proof.to_json(), ensure_ascii=False)))
    t_prove, c_prove = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    report = verify_proof(back)
    t_verify, c_verify = time.perf_counter() - t0, time.process_time() - c0
    verdicts = [c.verdict for c in proof.claims]
    falsified = verdicts.count("falsified")
    proved = verdicts.count("proved")
    considered = len(proof.claims) + len(proof.not_attempted) - falsified
    slow = sorted(proof.claims, key=lambda c: -(c.seconds or 0))[:slowest]
    return {"model": path.stem + "".join(f" ({k} = {v})" for k, v in (overrides or {}).items()),
            "load": t_load, "prove": t_prove, "verify": t_verify, "prove_cpu": c_prove,
            "verify_cpu": c_verify, "classes": len(proof.classes),
            "proved": proved, "not_proved": verdicts.count("not_proved"), "falsified": falsified,
            "not_attempted": len(proof.not_attempted), "share": f"{proved}/{considered}",
            "ok": report.ok, "slow": [(c.id, c.method, c.seconds or 0) for c in slow]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", help="model files (default: models/*.toml)")
    ap.add_argument("--slowest", type=int, default=0, help="list the N slowest claims per model")
    ap.add_argument("--out", type=Path, help="also write each proof file to this folder")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                    help="override a parameter of every model, e.g. p=10000 (as certify prove --set)")
    args = ap.parse_args()
    overrides = parse_overrides(args.overrides)
    paths = [Path(p) for p in args.models] or sorted((ROOT / "models").glob("*.toml"))
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.1f} at start")
    print("| model | proved | not proved | falsified | not attempted | proved / not falsified "
          "| classes | prove s (CPU s) | verify s (CPU s) | verify ok |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for p in paths:
        r = run(p, args.slowest, args.out, overrides)
        print(f"| {r['model']} | {r['proved']} | {r['not_proved']} | {r['falsified']} | "
              f"{r['not_attempted']} | {r['share']} | {r['classes']} | "
              f"{r['prove']:.1f} ({r['prove_cpu']:.1f}) | {r['verify']:.1f} ({r['verify_cpu']:.1f}) | "
              f"{'yes' if r['ok'] else 'NO'} |", flush=True)
        for cid, method, sec in r["slow"]:
            print(f"|   {cid} ({method}) | | | | | | | {sec:.1f} | | |")
    print(f"# load average {os.getloadavg()[0]:.1f} at the end")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
