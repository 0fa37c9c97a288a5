"""The catalogue of condition kinds is the one list: every class, checker and prover agrees with it."""

from __future__ import annotations

from pathlib import Path

import pytest

from certify.conditions import catalogue
from certify.conditions.registry import conditions_for
from certify.model.loader import load_model

ROOT = Path(__file__).resolve().parents[1]
MODELS = sorted((ROOT / "models").glob("*.toml")) + sorted((ROOT / "tests" / "data").glob("*.toml"))


def test_kinds_are_unique_and_refs_name_the_paper():
    assert len(set(catalogue.KINDS)) == len(catalogue.CATALOGUE)
    for row in catalogue.CATALOGUE:
        assert row.ref.startswith(("Def. ", "Thm. ")), row
        assert row.pattern.startswith(row.kind)


def test_unknown_kind_names_the_known_ones():
    with pytest.raises(KeyError, match=r"mclf\.decrease"):
        catalogue.entry("mclf.decreese")


@pytest.mark.parametrize("path", MODELS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_condition_class_agrees_with_the_catalogue(path):
    model = load_model(path)
    conds = conditions_for(model)
    for c in conds:
        row = catalogue.entry(c.kind)
        assert c.ref == row.ref, c.id
        assert c.subject_kind == row.subject, c.id
    assert [c.id for c in conds] == catalogue.model_condition_ids(model)
