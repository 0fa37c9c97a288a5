"""certify report: files, determinism, self-contained page, headless-Chromium render."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _browser import probe_page

from certify.conditions.base import CheckSettings
from certify.model.loader import load_model
from certify.report import plots
from certify.report.build import build_report, default_model_path

TINY = """
format = "certify/1"
[model]
name = "tiny_disc"
title = "One robot-less disc <b>barrier</b> & friends"
delay_bound = 0.1
[parameters]
etabar = 1.0
cx = 0.5
[[subsystem]]
name = "s1"
states = ["x", "y"]
inputs = ["u"]
f = ["-1", "0"]
g = [["0"], ["1"]]
region = [[-3.0, 3.0], [-3.0, 3.0]]
initial = ["2.5", "0.2"]
[[barrier]]
name = "disc"
subsystem = "s1"
h = "(x - cx)**2 + y**2 - 1"
B1 = "1/((x - cx)**2 + y**2 - 1)"
eta = "etabar*s"
alpha1 = "s"
alpha2 = "s"
[controller.qp]
solver = "auto"
on_infeasible = "least-violation"
[simulation]
t_final = 0.5
step = 0.01
controllers = ["qp"]
"""


def _build(tmp: Path, name: str):
    src = tmp / "tiny.toml"
    src.write_text(TINY)
    model = load_model(str(src), {})
    out = tmp / name
    data = build_report(model, out, CheckSettings(samples=20, seed=3, search_iterations=20),
                        f"certify report {src} --out {out} --samples 20 --seed 3")
    return data, out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    return _build(tmp, "a")


def _strip_timing(doc):
    for s in doc["simulations"]:
        s.pop("wall_s")
    return doc


def test_files_and_result_document(report):
    data, out = report
    for f in ("index.html", "result.json", "summary.md"):
        assert (out / f).stat().st_size > 0
    doc = json.loads((out / "result.json").read_text())
    assert doc["format"] == "certify-result/1"
    assert [c["id"] for c in doc["conditions"]] == [c.id for c in data.check.conditions]
    (sim,) = doc["simulations"]
    assert {"controller", "safe", "min_h", "reached", "final_distance", "max_input", "steps",
            "wall_s"} <= set(sim)
    assert sim["controller"] == "qp"
    md = (out / "summary.md").read_text()
    for c in data.check.conditions:
        assert c.id in md and c.status in md


def test_page_self_contained_and_honest(report):
    data, out = report
    page = (out / "index.html").read_text()
    assert "<script" not in page.lower()
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", page)
    body = page.split('<table id="verdict-table">', 1)[1].split("</tbody>", 1)[0]
    rows = re.findall(r"<tr class=\"(\w+)\">", body)
    assert rows == [c.status for c in data.check.conditions]
    # model text is escaped, the model file and the command are on the page
    assert "<b>barrier</b>" not in page and "&lt;b&gt;barrier&lt;/b&gt;" in page
    assert "--seed 3" in page and "h = &quot;(x - cx)**2" in page
    falsified = [c for c in data.check.conditions if c.status == "falsified"]
    assert falsified, "the tiny model's decrease condition (8) fails right of the disc"
    for c in falsified:
        assert f'id="c-{c.id}"' in page


def test_same_seed_same_result(report, tmp_path):
    _, out = report
    _, out2 = _build(tmp_path, "b")
    a = _strip_timing(json.loads((out / "result.json").read_text()))
    b = _strip_timing(json.loads((out2 / "result.json").read_text()))
    assert a == b


def test_disc_obstacles_exact():
    src = default_model_path()
    assert src.is_file()
    model = load_model(str(Path(__file__).parent.parent / "models" / "barrier_fails.toml"), {})
    (d,), skipped = plots.disc_obstacles(model)
    assert skipped == [] and (d.cx, d.cy, d.r) == (0.0, 0.0, 1.0)


def test_svg_deterministic():
    import numpy as np

    a = plots.dscp_plot({"d": ([1.0, 0.1, 0.01], [1.0, 0.01, 0.0])}, "x")
    b = plots.dscp_plot({"d": ([1.0, 0.1, 0.01], [1.0, 0.01, np.float64(0.0)])}, "x")
    assert a == b and a.startswith("<svg")


@pytest.mark.browser
def test_renders_in_headless_chromium(report, tmp_path):
    data, out = report
    res = probe_page((out / "index.html").read_text(), tmp_path)
    assert res["errors"] == []
    assert res["fetches"] == []
    assert res["svgs"] >= 4 and res["empty"] == 0 and res["badimgs"] == 0
    assert res["rows"] == len(data.check.conditions)


def test_input_norms_follow_the_trajectory():
    """‖u_i(t)‖ on the page is the norm of the recorded input (a name mismatch once made it 0)."""
    import numpy as np

    from certify.model.loader import loads_model
    from certify.report.closed_loop import _per_sub
    from certify.simulate import simulate

    model = loads_model(TINY)
    sim = simulate(model, "qp")
    per = _per_sub(sim, model)["s1"]
    u = sim.trajectory.u[0, :, 0]
    assert np.nanmax(np.abs(u)) > 0
    np.testing.assert_allclose(per["unorm"], np.abs(u))
