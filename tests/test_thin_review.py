"""Def. 5 defects a reviewer derived by hand (headers of the model files): the verdict must not
be the wrong word, on several seeds.

* ``dscp_hidden_zero``: a coefficient log 6 − log 2 − log 3 is 0 but not structurally; the
  exact limit along a ray took the float of its 30-digit evaluation (noise ~1e-165) for a
  positive leading coefficient and falsified a true Def. 5.  Never *falsified*.
* ``dscp_tolerance_line``: a_i = x1⁴ and |b_i| = (x1 − x2)² + x1⁴ are both below the relative
  tolerance of a scale ~‖φ‖² on small shells, and r_i = a_i/|b_i| = 1 along x1 = x2; the
  tolerance read a_i as 0 there, the curve fell to 0 and passed a false Def. 5.  Never
  *passed*.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from certify import check
from certify.conditions.base import CheckSettings
from certify.model.loader import load_model

THIN = Path(__file__).resolve().parent / "data" / "thin"


@pytest.mark.parametrize(("name", "never"), [("dscp_hidden_zero", "falsified"),
                                             ("dscp_tolerance_line", "passed")])
@pytest.mark.parametrize("seed", [0, 7])
def test_reviewed_dscp_defects_never_get_the_wrong_word(name, never, seed):
    model = load_model(THIN / f"{name}.toml")
    res = {c.id: c for c in check(model, CheckSettings(samples=1000, seed=seed)).conditions}
    assert res["dscp[s1]"].status != never, res["dscp[s1]"].message[:300]
