"""The content-keyed cache of generated code (certify.numeric.codecache) and the fused paths.

A cached evaluator must be bit-for-bit the evaluator compiled afresh; a corrupt or foreign
entry is never executed; ``--no-cache`` writes nothing; conditions built one at a time and the
report's histograms drawn during the check give the same documents as before.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from certify.conditions import catalogue
from certify.conditions.base import CheckSettings
from certify.conditions.groups import condition_factories
from certify.conditions.registry import check_model, check_with_histograms
from certify.model.loader import load_model
from certify.numeric import codecache
from certify.numeric import compile as comp
from certify.numeric.history import evaluate_features, region_box, sample_histories
from certify.report.build import margin_samples

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "scalar_delay.toml"


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    """An empty cache directory and empty in-process tables."""
    monkeypatch.setenv(codecache.CACHE_ENV, str(tmp_path))
    monkeypatch.delenv(codecache.NO_CACHE_ENV, raising=False)
    _forget()
    yield tmp_path
    _forget()


def _forget() -> None:
    codecache._MEMORY.clear()
    comp._FUNCTIONS.clear()
    comp._QUANTITIES.clear()


def _compile(model):
    q = comp.quantities(model)
    return comp.compile_quantities(q, model.values, model.features.symbols())


def _values(model, ev):
    hist = sample_histories(model, 257, np.random.default_rng(3), box=region_box(model))
    return ev(evaluate_features(model, hist, list(ev.features)))


def test_cached_evaluator_is_bit_identical(cache):
    model = load_model(MODEL, overrides={"k": 1, "r": 0.1})
    fresh = _compile(model)
    files = sorted(cache.glob("*.json"))
    assert files, "a compilation stores its code"
    _forget()  # a new process: only the disk remains
    again = _compile(model)
    assert again._fn is not fresh._fn
    a, b = _values(model, fresh), _values(model, again)
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True) and a[k].dtype == b[k].dtype
    assert again.features == fresh.features and again.shapes == fresh.shapes


def test_key_covers_the_inputs(cache):
    x, y = sp.symbols("x y")
    k1 = codecache.digest("t", [[x + y], [1]])
    assert k1 == codecache.digest("t", [[sp.Symbol("x") + sp.Symbol("y")], [1]])
    assert k1 != codecache.digest("t", [[x - y], [1]])
    assert k1 != codecache.digest("t", [[x + y], [2]])
    assert k1 != codecache.digest("u", [[x + y], [1]])
    assert k1 != codecache.digest("t", [[sp.Symbol("x", positive=True) + y], [1]])
    assert codecache.digest("t", [sp.Float(0.1)]) != codecache.digest("t", [sp.Rational(1, 10)])
    # parameter values are part of the key: an override never reads another value's code
    m1 = load_model(MODEL, overrides={"k": 1, "r": 0.1})
    m2 = load_model(MODEL, overrides={"k": 2, "r": 0.1})
    _compile(m1)
    n1 = len(list(cache.glob("*.json")))
    _compile(m2)
    assert len(list(cache.glob("*.json"))) > n1


def test_corrupt_entries_are_ignored_and_rebuilt(cache):
    model = load_model(MODEL)
    fresh = _values(model, _compile(model))
    files = sorted(cache.glob("*.json"))
    for f in files:
        f.write_text(f.read_text()[:37])  # truncated
    _forget()
    model = load_model(MODEL)  # nothing compiled cached on the model either
    ev = _compile(model)
    for k, v in _values(model, ev).items():
        assert np.array_equal(v, fresh[k], equal_nan=True)
    for f in files:  # rebuilt entries are whole again
        assert json.loads(f.read_text())["format"] == codecache.FORMAT


def _forge(path: Path, source: str) -> None:
    entry = json.loads(path.read_text())
    entry["source"] = source
    entry["digest"] = codecache._entry_digest(source, entry["imports"], entry["meta"])
    path.write_text(json.dumps(entry))


@pytest.mark.parametrize("source", [
    "def _lambdifygenerated(_f0):\n    return __import__('os').getcwd()\n",
    "def _lambdifygenerated(_f0):\n    return _f0.__class__\n",
    "import os\ndef _lambdifygenerated(_f0):\n    return [_f0]\n",
    "def _lambdifygenerated(_f0):\n    return [open('x')[0]]\n",
    "def _lambdifygenerated(_f0):\n    return [(lambda: 1)()]\n",
    "def other(_f0):\n    return [_f0]\n",
])
def test_foreign_code_is_never_executed(cache, source):
    model = load_model(MODEL)
    _compile(model)
    for f in cache.glob("*.json"):
        _forge(f, source)
    _forget()
    key = Path(next(iter(cache.glob("*.json")))).stem
    assert codecache.load(key) is None
    _compile(model)  # compiles afresh instead of running the forged text


def test_no_cache_writes_nothing(cache, monkeypatch):
    monkeypatch.setenv(codecache.NO_CACHE_ENV, "1")
    model = load_model(MODEL)
    _compile(model)
    assert not list(cache.glob("*.json"))


def test_cli_flag_turns_the_disk_off(cache, monkeypatch):
    from certify.cli import args as common

    monkeypatch.delenv(codecache.NO_CACHE_ENV, raising=False)
    import argparse

    p = argparse.ArgumentParser()
    common.add_model_arguments(p)
    ns = p.parse_args([str(MODEL), "--no-cache"])
    common.apply_cache_flag(ns)
    assert codecache.disabled()


@pytest.mark.parametrize("path", sorted([*ROOT.glob("models/*.toml"), *ROOT.glob("tests/data/*.toml")]),
                         ids=lambda p: p.stem)
def test_factories_list_the_catalogue_ids_without_building(path):
    model = load_model(path)
    if model.families:
        pytest.skip("families are checked locally")
    ids = [i for i, _ in condition_factories(model)]
    assert ids == list(catalogue.model_condition_ids(model))


def test_histograms_during_the_check_are_the_report_histograms(cache):
    model = load_model(ROOT / "tests" / "data" / "obstacle.toml")
    settings = CheckSettings(samples=400, seed=2)
    plain = check_model(model, settings)
    fused, margins, notes, _ = check_with_histograms(model, settings, 200)
    assert json.dumps(fused.to_json()) == json.dumps(plain.to_json())
    again, notes2 = margin_samples(model, CheckSettings(samples=200, seed=2))
    assert notes == notes2 and margins.keys() == again.keys()
    for k in margins:
        assert np.array_equal(margins[k], again[k], equal_nan=True)
