"""Windows of θ next to a cut of the feature-space grid, narrower than its cells (search.feature_space).

The red team's model (DI1): ``ẋ = u``, ``V = x² + c·∫_{-1}^0∫_s^0 x²`` (a plain double integral,
``= ∫ (θ + 1) x² dθ``), ``ρ = r·s``.  On ``{b_i = 0} = {x(0) = 0}`` the decrease margin of (5) is

    a = −c ∫ x² + r c ∫ (θ + 1) x² = c ∫ (r(θ + 1) − 1) x² dθ,

whose weight is positive exactly on ``θ > 1/r − 1``: for ``r > 1`` a window ``(−(r − 1)/r, 0]`` next
to θ = 0, and ``sup a = c ∫ max(r(θ + 1) − 1, 0) dθ = c (r − 1)² / (2r)`` (x = ±1 on the window).
With ``r = 1.0001`` or ``1.000001`` the window lies inside the last of 2048 equal cells, whose
average weight is negative: the search must resolve it (cells halving towards θ = 0) and find
the violation; ``r = 0.99`` makes ``a ≤ 0`` everywhere (true), which must stay passed.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

import certify
from certify.search.feature_space import FeatureSpace, feature_space_text

_DI1 = '''
format = "certify/1"
[model]
name = "DI1_double_integral"
delay_bound = 1.0
[parameters]
r = {r!r}
c = 100.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["0"]
g = [["1"]]
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
V2 = "c*double_integral(x**2, 1)"
rho = "r*s"
'''


def _decrease(r: float) -> certify.ConditionResult:
    model = certify.loads_model(_DI1.format(r=r))
    report = certify.check(model, certify.CheckSettings(samples=1000, seed=0))
    (res,) = [c for c in report.conditions if c.id == "mclf.decrease[s1]"]
    return res


@pytest.mark.parametrize("r", [1.0001, 1.000001])
def test_window_next_to_theta_zero_is_falsified(r):
    res = _decrease(r)
    assert res.status == "falsified", res.message
    cx = res.counterexample
    assert cx is not None
    # a genuine violation (margin < 0 in certify's sign: inf_u(a + b u) = a > 0), re-evaluated,
    # and no larger than the supremum of a over the achievable set
    sup_a = 100.0 * (r - 1) ** 2 / (2 * r)
    assert cx.reevaluated_margin < 0 and cx.margin < 0
    assert -cx.reevaluated_margin <= sup_a * (1 + 1e-6)
    assert -cx.reevaluated_margin >= 0.5 * sup_a  # the window was resolved, not grazed


def test_no_window_stays_passed():
    res = _decrease(0.99)  # r(θ + 1) − 1 < 0 on [−1, 0]: a ≤ 0 on {b_i = 0}, (5) holds
    assert res.status in ("passed", "proved"), res.message
    if "feature-space search" in res.message:  # the statement says what was resolved
        assert "halving down to" in res.message


def _window_model(v2: str):
    return certify.loads_model(f'''
format = "certify/1"
[model]
name = "window"
delay_bound = 1.0
[[subsystem]]
name = "s1"
states = ["x"]
inputs = []
f = ["-x"]
g = []
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2"
V2 = "{v2}"
rho = "s"
''')


@pytest.mark.parametrize("eps", [1e-4, 1e-6, 1e-8])
@pytest.mark.parametrize("v2, exact", [
    # next to θ = 0 (the DI1 weight): ∫ max(0, θ + ε) = ε²/2
    ("integral((theta + {e})*x**2, -1, 0)", lambda e: e * e / 2),
    # next to an interior integration limit b = −0.3: ∫_{−0.3−ε}^{−0.3} (θ + 0.3 + ε) = ε²/2
    ("integral((theta + 0.3 + {e})*x**2, -1, -0.3)", lambda e: e * e / 2),
    # on both sides of a kink at θ = −0.4: ∫ max(0, ε − |θ + 0.4|) = ε²
    ("integral(({e} - abs(theta + 0.4))*x**2, -1, 0)", lambda e: e * e),
])
def test_support_resolves_a_window_next_to_a_cut(v2, exact, eps):
    fs = FeatureSpace(_window_model(v2.format(e=repr(eps))), None)
    h = fs.support(np.ones(fs.k))
    # every cell the oracle picks lies in the window (no positive value from averaging), and
    # whole cells of at least half the window's width on each side of the cut are picked
    assert h <= exact(eps) * (1 + 1e-6) + 1e-300
    assert h >= 0.7 * exact(eps)
    assert fs.graded is not None and fs.graded < 1e-8
    assert fs.resolution == pytest.approx(1 / 2048)
    # a few hundred cells at most on top of the grid
    assert fs.edges.size - 1 <= 2048 + 300


def test_resolution_text_names_the_graded_cells():
    fs = FeatureSpace(_window_model("integral((theta + 1)*x**2, -1, 0)"), None)
    # a smooth weight: no cell split by refinement, so the finest (non-graded) cell is the grid's
    assert fs.finest == pytest.approx(fs.resolution)
    assert fs.graded < 1e-8
    text = feature_space_text({"branches": ["(no constraint)"], "skipped": [], "resolution": fs.resolution,
                               "finest_cell": fs.finest, "graded_cell": fs.graded})
    assert "θ-cells ≤ 0.00049 wide" in text and "halving down to 3.7e-09 towards every cut" in text
    assert "the search can represent a window next to a cut" in text  # representable, not found


def test_a_transcendental_kink_is_a_cut():
    """g = θ + 0.5 + 0.01 sin 10θ has a root sympy cannot solve for: it is bracketed where g
    changes sign, and the cut sits on it to the float."""
    w = "exp(2*theta) - 1e4*min(1e-6, max(0, theta + 0.5 + 0.01*sin(10*theta)))"
    fs = FeatureSpace(_window_model(f"integral(({w})*x**2, -1, 0)"), None)
    assert not fs.unsolved_kinks
    g = fs.edges + 0.5 + 0.01 * np.sin(10 * fs.edges)
    assert np.min(np.abs(g)) < 1e-15


def test_a_kink_that_cannot_be_placed_is_named_not_claimed():
    """A kink argument undefined on part of [−Δ, 0] (√ of a negative number) is no cut, and
    the message says so instead of claiming every kink is graded."""
    from certify.search.feature_space import _breakpoints

    theta = sp.Symbol("theta", real=True)
    unsolved: list[str] = []
    assert _breakpoints(sp.Max(0, sp.sqrt(theta + sp.Rational(1, 2)) - sp.Rational(1, 10)), -1.0,
                        unsolved) == set()
    assert unsolved == ["1/10 - sqrt(theta + 1/2) = 0"]
    text = feature_space_text({"branches": ["(no constraint)"], "skipped": [], "resolution": 1e-3,
                               "finest_cell": 1e-3, "graded_cell": 1e-9, "unsolved_kinks": unsolved})
    assert "kinks of a weight not solved for, so no cuts: 1/10 - sqrt(theta + 1/2) = 0" in text


@pytest.mark.slow
@pytest.mark.parametrize("name", ["decrease_ramp_1e-8", "decrease_transcendental_kink"])
def test_a_window_at_a_kink_is_falsified(name):
    """A weight whose min/max ramp is 1e-8 wide, and one whose kink sympy cannot solve for
    (tests/data/thin/): the kinks are cuts, the graded cells beside them resolve the window
    (both passed before)."""
    from pathlib import Path

    model = certify.load_model(Path(__file__).parent / "data" / "thin" / f"{name}.toml")
    report = certify.check(model, certify.CheckSettings(samples=1000, seed=0))
    assert {c.id: c.status for c in report.conditions}["mclf.decrease[s1]"] == "falsified"
