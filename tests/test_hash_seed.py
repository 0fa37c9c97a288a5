"""Same seed, same result: nothing a document shows may depend on Python's string hashing.

The feature table's order is the order of features in every message and evidence list
(``where_text``), and features are interned while deriving D⁺V_i2 — so a derivation that
walks a ``set`` of symbols gives an order that changes with ``PYTHONHASHSEED``.  Each model
is derived in fresh interpreters with different hash seeds, with and without the code cache,
and the tables must agree.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = """
import sys
import certify
from certify.conditions.groups import condition_factories
m = certify.load_model(sys.argv[1])
for cid, make in condition_factories(m):
    if cid.startswith(("mclf.decrease", "mcbf.decrease")):
        make()
print("|".join(str(s) for s in m.features.symbols()))
"""


def _table(model: str, seed: int, cache: Path | None = None) -> str:
    env = {**os.environ, "PYTHONHASHSEED": str(seed)}
    env.pop("CERTIFY_NO_CACHE", None)
    if cache is None:
        env["CERTIFY_NO_CACHE"] = "1"
    else:
        env["CERTIFY_CACHE_DIR"] = str(cache)
    out = subprocess.run([sys.executable, "-c", PROBE, str(ROOT / model)], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=300, check=True)
    return out.stdout.strip()


def test_feature_order_does_not_depend_on_the_hash_seed_or_the_cache(tmp_path):
    # walking a set of symbols gave py(t-1/2) first without the cache, px(t-1/2) with an
    # empty one (the set's insertion history differed)
    model = "tests/data/obstacle.toml"
    tables = {"seed 0": _table(model, 0), "seed 1": _table(model, 1),
              "seed 0, empty cache": _table(model, 0, tmp_path / "cache")}
    assert len(set(tables.values())) == 1, tables
    # D⁺V2 interns both delayed point values, in the order of their states
    assert tables["seed 0"].split("|")[-2:] == ["px(t-1/2)", "py(t-1/2)"]
