"""certify.strategies: user-style @given tests and shrinking."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from certify.errors import UsageError
from certify.model.loader import load_model
from certify.numeric.history import History
from certify.strategies import equilibrium_history, histories, quantities

MODEL = load_model("models/scalar_delay.toml")


@given(histories(MODEL))
def test_user_style_V_nonnegative(h):
    # What a user writes against their own functional: V = x² + c∫x² ≥ 0.
    assert isinstance(h, History) and h.batch == 1
    assert quantities(MODEL, h, ["V[s1]"])["V[s1]"][0] >= 0


@given(histories(MODEL, box=([-0.5], [0.25]), batch=3))
def test_values_stay_in_box(h):
    assert h.batch == 3
    for arr in [h.left, h.right, *h.points.values()]:
        assert np.all(arr >= -0.5) and np.all(arr <= 0.25) and np.all(np.isfinite(arr))


def test_shrinks_to_equilibrium():
    from hypothesis import find

    found = find(histories(MODEL), lambda h: True, settings=settings(database=None))
    eq = equilibrium_history(MODEL)
    assert np.array_equal(found.left, eq.left) and not found.points


@pytest.mark.slow
def test_finds_thin_set_with_points():
    # x(0) > 1.5 and x(t−τ) < −1.5 simultaneously: needs independent point values or a
    # linear piece; the strategy must reach it.
    from hypothesis import find

    found = find(histories(MODEL),
                 lambda h: h.value_at(0.0)[0, 0] > 1.5 and h.value_at(-1.0)[0, 0] < -1.5,
                 settings=settings(database=None, max_examples=2000))
    assert found.value_at(0.0)[0, 0] > 1.5


@pytest.mark.parametrize("kw", [{"batch": 0}, {"family": "smooth"}, {"box": ([1.0], [0.0])}])
def test_bad_arguments(kw):
    with pytest.raises(UsageError):
        histories(MODEL, **kw)


@given(st.data())
def test_draw_interactively(data):
    h = data.draw(histories(MODEL, family="constant", points=False))
    assert np.all(h.left == h.left[:, :, :1])
