"""Red-team cases for ``dscp[i]`` (Def. 5): thin sets where |b_i| is small must not pass."""

from __future__ import annotations

import pytest

import certify

_DELAY = """
format = "certify/1"
[model]
name = "{name}"
delay_bound = 0.5
[[subsystem]]
name = "s1"
states = ["x"]
inputs = ["u"]
f = ["x"]
g = [["{g}"]]
region = [[-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2/2"
rho = "s"
"""

# a = 1.5 x², b = x g; on the plane x(t-.5) = .3 x: r = 1.5/|x|³ (D2), 1.5/|x| (D3) -> inf
D2 = _DELAY.format(name="D2_dscp_delay_ratio", g="sqrt(abs(delay(x, 0.5) - 0.3*x)) + x**4")
D3 = _DELAY.format(name="D3_dscp_smooth", g="sqrt(sqrt((delay(x, 0.5) - 0.3*x)**2 + x**8))")
# true DSCP: g = (l² + x²)^(1/4) >= |x|^(1/2), so r <= 1.5 |x|^(1/2) -> 0
D3_TRUE = _DELAY.format(name="D3_true", g="sqrt(sqrt((delay(x, 0.5) - 0.3*x)**2 + x**2))")

T1 = """
format = "certify/1"
[model]
name = "T1_tolerance_cancel"
delay_bound = 0.1
[parameters]
M = 1e8
d = 0.1
[[subsystem]]
name = "s1"
states = ["x", "y"]
inputs = ["u"]
f = ["-(M - d)*x/2", "-M*y/2"]
g = [["0"], ["1"]]
region = [[-1.0, 1.0], [-1.0, 1.0]]
[[lyapunov]]
subsystem = "s1"
V1 = "x**2 + y**2"
rho = "M*s"
"""


def _dscp(text: str, seed: int):
    rep = certify.check(certify.loads_model(text), certify.CheckSettings(samples=4000, seed=seed))
    (res,) = [c for c in rep.conditions if c.id == "dscp[s1]"]
    return res


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("text", [D2, D3], ids=["D2", "D3"])
def test_thin_plane_falsified(text, seed):
    res = _dscp(text, seed)
    assert res.status == "falsified", res.message
    assert res.counterexample is not None


def test_tolerance_cancel_not_passed():
    res = _dscp(T1, 0)
    assert res.status != "passed", res.message


@pytest.mark.parametrize("seed", [0, 1])
def test_true_variant_passes(seed):
    res = _dscp(D3_TRUE, seed)
    assert res.status == "passed", res.message
