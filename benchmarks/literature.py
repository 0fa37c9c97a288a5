"""The literature scoreboard: certify's bracket beside the published delay margins / gain ranges.

One row per crossing of ``tests/data/literature/scoreboard.toml`` (sources there and in
``tests/test_literature.py``): the published value, the closed form, certify's certified
unstable end (an ``unstable_root`` certificate, re-verified here), the spectrum's stable-side
value (evidence), the gap, and the proved end per functional class — not available yet
(it needs synthesized certificates).
Run: python benchmarks/literature.py [--tol T] [--scan N]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from certify.model.loader import load_model
from certify.spectrum.enclose import verify_unstable_root
from certify.spectrum.margin import margin, nearest_crossing

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

HERE = Path(__file__).resolve().parents[1] / "tests" / "data" / "literature"
CLASSES = ("delay-independent Krasovskii", "model-transformed")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tol", type=float, default=1e-5)
    ap.add_argument("--scan", type=int, default=11)
    args = ap.parse_args(argv)
    rows = tomllib.loads((HERE / "scoreboard.toml").read_text(encoding="utf-8"))["row"]
    cache: dict[tuple, tuple] = {}
    head = (f"{'model':26} {'par':4} {'direction':14} {'published':>11} {'closed form':>12} "
            f"{'unstable (cert.)':>17} {'stable (evid.)':>15} {'gap':>8} {'|u − pub|':>9} "
            f"{'verify':>6} {'time':>6}  proved end")
    print(head)
    print("-" * len(head))
    bad = 0
    for row in rows:
        key = (row["model"], row["param"], row["lo"], row["hi"])
        if key not in cache:
            t0 = time.perf_counter()
            res = margin(load_model(HERE / row["model"]), row["param"], row["lo"], row["hi"],
                         tol=args.tol, scan=args.scan)
            cache[key] = (res, time.perf_counter() - t0)
        res, dt = cache[key]
        c = nearest_crossing(res, row["direction"], row["published"])
        if c is None:
            print(f"{row['model']:26} {row['param']:4} {row['direction']:14} {row['published']:11.6f}  "
                  "no crossing found")
            bad += 1
            continue
        ok = verify_unstable_root(c.certificate)
        err = abs(c.unstable_value - row["published"])
        bad += (not ok) or err >= 1e-4
        print(f"{row['model']:26} {row['param']:4} {row['direction']:14} {row['published']:11.6f} "
              f"{row['exact']:12.7f} {c.unstable_value:17.8f} {c.stable_value:15.8f} {c.gap:8.1e} "
              f"{err:9.1e} {'ok' if ok else 'FAIL':>6} {dt:5.1f}s  "
              + f"— (needs synthesis: {'; '.join(CLASSES)})")
    print(f"\n{len(rows) - bad}/{len(rows)} rows: certified unstable end within 1e-4 of the published "
          "value, certificate re-verified in arb")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
