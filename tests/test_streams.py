"""Random streams: one per condition id, distinct across the thousands of ids of a family."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from certify import CheckSettings
from certify.conditions import catalogue


def _family_ids(p: int) -> list[str]:
    names = [f"s{i}" for i in range(p)]
    return catalogue.condition_ids(names, [f"b{i}" for i in range(p)], names)


def _weighted_sum(text: str) -> int:
    """A weighted character sum: the digest streams must NOT be keyed by (it collides)."""
    return sum((i + 1) * ord(c) for i, c in enumerate(text)) % 2**32


def test_thousands_of_family_ids_get_distinct_streams():
    ids = _family_ids(1000)
    assert len(ids) == len(set(ids)) > 8000
    # the test can fail: a weighted character sum gives hundreds of these ids one stream
    assert len({_weighted_sum(i) for i in ids}) < len(ids) - 100
    settings = CheckSettings(seed=0)
    first = {tuple(settings.rng(i).integers(0, 2**63, size=2)) for i in ids}
    assert len(first) == len(ids)


def test_salts_of_the_local_checker_are_distinct():
    from certify.conditions.base import stream

    keys = [f"local:{k}:{i}" for k in catalogue.LOCAL_KINDS for i in range(2000)]
    first = {tuple(stream(0, key, 1, 2).integers(0, 2**63, size=2)) for key in keys}
    assert len(first) == len(keys)


@given(st.text(min_size=1, max_size=40), st.integers(0, 2**32 - 1))
def test_same_seed_and_id_same_stream(cid, seed):
    s = CheckSettings(seed=seed)
    assert np.array_equal(s.rng(cid).random(4), s.rng(cid).random(4))


@given(st.text(min_size=1, max_size=40), st.integers(0, 2**31 - 1))
def test_different_seeds_different_streams(cid, seed):
    assert CheckSettings(seed=seed).rng(cid).random() != CheckSettings(seed=seed + 1).rng(cid).random()
