"""Wall time of `certify check models/robots.toml` against an earlier revision, in one run.

Both checkouts run the same command in fresh processes, in turns (A B A B …), so the load of
a shared machine falls on both alike; the best of each side and the ratio are printed, with
the verdict counts of the last run of each (they must agree).  The baseline is a git revision
checked out into a temporary worktree (default: the one named below).

Run: python benchmarks/robots_check.py [--baseline-rev REV] [--rounds N] [--model PATH]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the last revision before the feature-space search entered the checkers
DEFAULT_BASELINE = "ce80f2d"


def _run(checkout: Path, model: Path, out: Path) -> float:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "certify", "check", str(model), "--json", str(out)],
                   cwd=checkout, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - t0


def _summary(path: Path) -> dict:
    return json.loads(path.read_text())["summary"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-rev", default=DEFAULT_BASELINE)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--model", default=str(ROOT / "models" / "robots.toml"))
    args = ap.parse_args()
    model = Path(args.model).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), args.baseline_rev],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            times: dict[str, list[float]] = {"baseline": [], "current": []}
            for _ in range(args.rounds):
                for name, co in (("baseline", base), ("current", ROOT)):
                    times[name].append(_run(co, model, Path(tmp) / f"{name}.json"))
                    print(f"{name:9s} {times[name][-1]:7.1f} s", flush=True)
            b, c = min(times["baseline"]), min(times["current"])
            print(f"baseline {args.baseline_rev}: best {b:.1f} s; current: best {c:.1f} s; "
                  f"ratio {c / b:.3f} (aim ≤ 1.25)")
            print(f"verdicts baseline {_summary(Path(tmp) / 'baseline.json')}")
            print(f"verdicts current  {_summary(Path(tmp) / 'current.json')}")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


if __name__ == "__main__":
    main()
