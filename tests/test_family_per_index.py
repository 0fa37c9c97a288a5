"""A family whose delays or integral windows differ per instance (a per-index parameter, or
``{i}``, inside ``delay(x, τ)`` or an integral's limits) is not a renaming of one instance:
parsing evaluates those arguments to numbers, so renaming the representative would give
every instance its delay.  Such a family is parsed instance by instance and checked like the
same model written out table by table.  (A per-index delay of 3/2 at one index of four,
where the Krasovskii window of 1/2 no longer covers it, passed everywhere before.)

Likewise a per-index input box: it enters (5) as numbers compiled into the local checker's
margin, so instances whose box differs from the representative's are checked on their own
(a box ±0.3 at one index passed with the representative's ±2)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from certify.cli import main
from certify.model.loader import load_model

DATA = Path(__file__).resolve().parent / "data" / "family_review"


def test_per_index_delay_and_window_reach_their_instance():
    m = load_model(DATA / "delay1.toml")
    assert [str(s.f[0]).count("t-3/2") for s in m.subsystems] == [1, 0, 0, 0]
    assert "subsystem" not in [f.kind for f in m.families]  # not renamings of one instance
    m = load_model(DATA / "window.toml")
    assert ["[-1/5,0]" in str(lv.V2) for lv in m.lyapunov] == [True, False, False, False]
    assert "lyapunov" not in [f.kind for f in m.families]


@pytest.mark.parametrize("name", ["delay1", pytest.param("window", marks=pytest.mark.slow), "ubox1"])
def test_family_checks_like_its_explicit_form(tmp_path, name):
    out = {}
    for form in (name, f"{name}_explicit"):
        path = tmp_path / f"{form}.json"
        code = main(["check", str(DATA / f"{form}.toml"), "--samples", "500", "--quiet", "--json", str(path)])
        doc = json.loads(path.read_text())
        out[form] = (code, {c["id"]: c["status"] for c in doc["conditions"]})
    assert out[name] == out[f"{name}_explicit"]
    assert out[name][1]["mclf.decrease[n1]"] == "falsified"



SET = Path(__file__).resolve().parent / "data" / "family_set"


def test_set_of_one_instances_window_reaches_that_instance(tmp_path):
    """``--set n1.tl=0.5`` on a scalar local parameter inside an integral's limits is a per-index
    value like an array's: the loaded n1 integrates over [−1/2, 0] (the others over [−1/4, 0]),
    and the family is checked as its array form is (header of local_window.toml: (5) fails
    for n1 only)."""
    m = load_model(SET / "local_window.toml", overrides={"n1.tl": 0.5})
    assert ["[-1/2,0]" in str(s.f[1]) for s in m.subsystems] == [True, False, False, False]
    docs = {}
    for form, extra in (("local_window", ["--set", "n1.tl=0.5"]), ("local_window_array", [])):
        path = tmp_path / f"{form}.json"
        code = main(["check", str(SET / f"{form}.toml"), *extra, "--samples", "500", "--quiet",
                     "--json", str(path)])
        docs[form] = (code, {c["id"]: c["status"] for c in json.loads(path.read_text())["conditions"]})
    assert docs["local_window"] == docs["local_window_array"]
    assert docs["local_window"][1]["mclf.decrease[n1]"] == "falsified"
    assert docs["local_window"][1]["mclf.decrease[n2]"] != "falsified"


def test_set_of_one_instances_region_and_equilibrium_reach_that_instance():
    """``--set n1.R=3`` (a region bound) and ``--set n1.E=0.5`` (the equilibrium) move n1's only."""
    m = load_model(SET / "local_region.toml", overrides={"n1.R": 3})
    assert [float(s.region[1][1]) for s in m.subsystems] == [3, 2, 2, 2]
    m = load_model(SET / "local_eq.toml", overrides={"n1.E": 0.5})
    assert [float(s.equilibrium[-1]) for s in m.subsystems] == [0.5, 0, 0, 0]
