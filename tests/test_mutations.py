"""Planted defects in single conditions of a passing model are caught (issue 3).

Base model: tests/data/network_passes.toml (every condition proved or passed).  Each
row plants one defect through a parameter override or a one-line text edit and names
the condition that must then be falsified.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from certify.conditions.base import CheckSettings
from certify.conditions.registry import check_model, conditions_for
from certify.model.loader import load_model, loads_model

DATA = Path(__file__).resolve().parent / "data"
NET = DATA / "network_passes.toml"
SCALAR = Path(__file__).resolve().parents[1] / "models" / "scalar_delay.toml"
ST = CheckSettings(samples=800, search_iterations=40)

MUTATIONS = [
    # (name, model file, overrides, text edit (old, new) or None, condition id that must fail)
    ("sign flipped in f_1", NET, {"sgn": -1}, None, "mclf.decrease[s1]"),
    ("coupling gain too large (ρ(M) = 4)", NET, {"g": 4, "q": 0.5}, None, "mclf.small_gain"),
    ("coupling too strong for γ", NET, {"q": 2}, None, "mclf.decrease[s2]"),
    ("wrong sign of V2 (D⁺V2 flips too)", SCALAR, {"c": -2}, None, "mclf.bounds[s1]"),
    ("Krasovskii weight too small", SCALAR, {"c": 0.2}, None, "mclf.decrease[s1]"),
    ("V1 not positive definite", NET, {}, ('V1 = "x1**2"', 'V1 = "x1**2 - x1**4/100"'), "mclf.bounds[s1]"),
    ("input gain vanishing too fast", DATA / "dscp_holds.toml", {}, ('g = [["1"]]', 'g = [["x**3"]]'),
     "dscp[s1]"),
]


@pytest.mark.parametrize(("name", "path", "overrides", "edit", "cid"), MUTATIONS,
                         ids=[m[0] for m in MUTATIONS])
def test_mutation_caught(name, path, overrides, edit, cid):
    text = Path(path).read_text()
    if edit is not None:
        assert edit[0] in text
        text = text.replace(edit[0], edit[1])
    m = loads_model(text, str(path), overrides=overrides) if overrides else loads_model(text, str(path))
    cond = next(c for c in conditions_for(m) if c.id == cid)
    r = cond.check(ST)
    assert r.status == "falsified", f"{name}: {r.message}"
    if r.counterexample is not None:
        assert r.counterexample.reevaluated_margin < 0
    else:
        assert r.evidence.get("violation")


def test_base_model_passes():
    rep = check_model(load_model(NET), ST)
    assert rep.exit_code == 0, [(c.id, c.status, c.message) for c in rep.conditions]
