"""certify report on family models (``count = N`` tables): the CLI's checker, summaries, size.

The ring of ``models/ring.toml`` has 3 conditions per subsystem plus ``mclf.small_gain``;
``--set gbar=0.6`` makes ρ(M) = 1.2, so ``mclf.small_gain`` is falsified (the file's
comments).  Above ``MAX_TABLE_ROWS`` = 200 conditions (p ≥ 67) the page summarises per kind.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path

import pytest
from _browser import probe_page

from certify.cli import main
from certify.conditions.base import CheckReport, CheckSettings, ConditionResult
from certify.errors import UsageError
from certify.model.loader import load_model
from certify.report import html as report_html
from certify.report.build import (
    SIMULATE_AUTO_MAX_SUBSYSTEMS,
    build_report,
    check_for_report,
    simulation_skip_reason,
)
from certify.report.limits import MAX_TABLE_ROWS

RING = str(Path(__file__).parent.parent / "models" / "ring.toml")
EXPLICIT = str(Path(__file__).parent / "data" / "ring_explicit.toml")


def _report(tmp: Path, *args: str) -> tuple[int, dict, str, str]:
    out = tmp / "report"
    rc = main(["report", RING, *args, "--out", str(out)])
    doc = json.loads((out / "result.json").read_text())
    return rc, doc, (out / "index.html").read_text(), (out / "summary.md").read_text()


def _comparable(doc: dict) -> dict:
    """A certify-result/1 document without what depends on how fast it ran, and without what the
    report adds to the check's document (the verdict per theorem and the findings)."""
    doc = dict(doc)
    doc.pop("timing", None)
    doc.pop("theorems", None)
    doc.pop("findings", None)
    doc.pop("simulations", None)
    doc.pop("simulations_skipped", None)
    return doc


def test_report_checks_a_family_as_certify_check_does(tmp_path):
    """Same seed ⇒ the report's result.json has the conditions `certify check --json` has."""
    args = ["--set", "p=12", "--samples", "16", "--seed", "5"]
    check_json = tmp_path / "check.json"
    rc_check = main(["check", RING, *args, "--json", str(check_json), "--quiet"])
    rc, doc, page, md = _report(tmp_path, *args, "--simulate", "no")
    ref = json.loads(check_json.read_text())
    assert rc == rc_check
    assert _comparable(doc) == _comparable(ref)
    assert doc["checker"]["local"] == ["dscp", "mclf.bounds", "mclf.decrease", "mclf.small_gain"]
    assert len(doc["conditions"]) == 3 * 12 + 1 <= MAX_TABLE_ROWS
    # a small family keeps the per-condition table
    body = page.split('<table id="verdict-table">', 1)[1].split("</tbody>", 1)[0]
    assert re.findall(r'<tr class="(\w+)">', body) == [c["status"] for c in doc["conditions"]]
    assert "kind-table" not in page
    # skipped on request, and said so on the page and in result.json
    assert doc["simulations"] == [] and doc["simulations_skipped"]["controllers"] == ["none", "sontag"]
    assert "--simulate no" in doc["simulations_skipped"]["reason"] and 'id="simulation-skipped"' in page
    assert "Closed loop not simulated" in md


def test_summary_lists_every_falsified_condition(tmp_path):
    """p = 100: 301 conditions summarised per kind; the falsified small gain is listed, not hidden."""
    rc, doc, page, md = _report(tmp_path, "--set", "p=100", "--set", "gbar=0.6", "--samples", "8",
                                "--simulate", "no")
    assert rc == 1 and len(doc["conditions"]) == 301 > MAX_TABLE_ROWS
    bad = [c for c in doc["conditions"] if c["status"] in ("falsified", "inconclusive")]
    falsified = [c["id"] for c in bad if c["status"] == "falsified"]
    assert "mclf.small_gain" in falsified
    # the kind table: one row per kind, its counts those of result.json
    kinds = page.split('<table id="kind-table">', 1)[1].split("</tbody>", 1)[0]
    rows = re.findall(r"<tr><td>([\w.]+)</td><td>[^<]*</td><td>(\d+)</td>", kinds)
    assert dict(rows) == {"mclf.bounds": "100", "mclf.decrease": "100", "dscp": "100",
                          "mclf.small_gain": "1"}
    # the verdict table lists exactly the conditions not proved or passed, falsified first
    body = page.split('<table id="verdict-table">', 1)[1].split("</tbody>", 1)[0]
    listed = re.findall(r'<tr class="(\w+)"><td>(?:<a href="#c-[^"]*">)?([^<]+)', body)
    assert [html.unescape(i) for _, i in listed] == falsified + [c["id"] for c in bad
                                                                 if c["status"] == "inconclusive"]
    assert 'id="c-mclf.small_gain"' in page and "Falsified: mclf.small_gain" in page
    assert "| mclf.small_gain | Def. 4(iii) | **falsified** |" in md
    assert re.search(r"\| mclf.small_gain \| Def. 4\(iii\) \| 1 \| 0 \| 0 \| \*\*1\*\* \|", md)
    # passed conditions are only counted (the kind table names where its worst margin is: with
    # one class per kind every member ties, and the first is named)
    assert "mclf.decrease[n" not in md.split("conditions not proved or passed", 1)[1]


def _fake_falsified(n: int) -> CheckReport:
    """A document with ``n`` falsified conditions (to test the caps, not a checker's output)."""
    conds = tuple(ConditionResult(f"mclf.decrease[n{i}]", "mclf.decrease", "Def. 4(ii), eq. (5)",
                                  f"n{i}", "falsified", 1, -1.0 - i, "falsified: planted",
                                  evidence={"violation": "planted for the test"})
                  for i in range(1, n + 1))
    return CheckReport(model="ring", seed=0, conditions=conds, certify_version="test")


def test_caps_say_how_many_more(tmp_path):
    """More falsified conditions than the page lists: 'and K more', every one in result.json."""
    model = load_model(RING, {"p": 8})
    n = MAX_TABLE_ROWS + 50
    data = build_report(model, tmp_path, CheckSettings(samples=4), "certify report (test)",
                        check=_fake_falsified(n), simulations=[])
    page = (tmp_path / "index.html").read_text()
    md = (tmp_path / "summary.md").read_text()
    doc = json.loads((tmp_path / "result.json").read_text())
    assert len(doc["conditions"]) == n and data.check.exit_code == 1
    body = page.split('<table id="verdict-table">', 1)[1].split("</tbody>", 1)[0]
    assert len(re.findall(r'<tr class="falsified">', body)) == report_html.LIST_CAP
    more = n - report_html.LIST_CAP
    assert f"… and {more} more not listed here ({more} falsified, 0 inconclusive" in page
    assert f"… and {more} more not listed ({more} falsified" in md
    assert page.count("<section id=") == report_html.SECTION_CAP
    assert f"… and {n - report_html.SECTION_CAP} more ({n - report_html.SECTION_CAP} falsified" in page
    assert f"… and {n - report_html.HEADLINE_CAP} more" in page
    # the worst margin of the kind and where it is
    assert f"<td>{-1.0 - n:.4g}</td><td>mclf.decrease[n{n}]</td>" in page


def test_simulation_skip_rules():
    small = load_model(RING, {"p": 8})
    big = load_model(RING, {"p": SIMULATE_AUTO_MAX_SUBSYSTEMS + 1})
    assert simulation_skip_reason(small) is None
    reason = simulation_skip_reason(big)
    assert f"{SIMULATE_AUTO_MAX_SUBSYSTEMS + 1} subsystems" in reason and "O(N) per step" in reason
    assert simulation_skip_reason(big, "yes") is None
    assert simulation_skip_reason(small, "no") == "--simulate no was given"
    with pytest.raises(UsageError, match="--simulate='sometimes'"):
        simulation_skip_reason(small, "sometimes")
    with pytest.raises(UsageError, match="--workers/--scheduler apply to models with families"):
        check_for_report(load_model(EXPLICIT, {}), CheckSettings(samples=4), workers=2)
    with pytest.raises(UsageError, match="checked locally"):
        check_for_report(small, CheckSettings(samples=4), jobs=2)


def test_many_subsystems_are_plotted_as_a_band(tmp_path):
    """Above MAX_CURVES subsystems: a band over all and the worst few, said in the caption."""
    from certify.simulate import simulate

    p = 16
    assert p > report_html.MAX_CURVES
    model = load_model(RING, {"p": p})
    sims = [simulate(model, c, t_final=0.3) for c in model.simulation.controllers]
    build_report(model, tmp_path, CheckSettings(samples=4, search=False), "certify report (test)",
                 simulations=sims)
    page = (tmp_path / "index.html").read_text()
    caption = f"{p} subsystems: light grey = min–max over all of them, grey = 5–95 %, dashed = median; " \
              f"drawn one by one: the {report_html.WORST_SHOWN} farthest from their equilibrium at the end"
    assert page.count(caption) == 2 * len(sims)  # V_i and ‖u_i‖ per controller
    assert page.count("; the largest: ") == len(sims)  # final distances: summarised
    doc = json.loads((tmp_path / "result.json").read_text())
    assert [len(s["final_distance"]) for s in doc["simulations"]] == [p, p]  # result.json: all


@pytest.fixture(scope="module")
def large(tmp_path_factory):
    """p = 300 (901 conditions), few samples, both controllers simulated (plotted as bands)."""
    tmp = tmp_path_factory.mktemp("large")
    return (tmp, *_report(tmp, "--set", "p=300", "--samples", "8"))


@pytest.mark.slow  # the p = 300 report takes most of a minute
def test_large_family_page_stays_small(large):
    _, rc, doc, page, md = large
    assert rc in (0, 1, 3)
    assert len(doc["conditions"]) == 901  # result.json keeps every condition
    # ≈ 0.7 MB, most of it the four band plots (1001 instants each), whatever the number of
    # subsystems; the same page without simulations was 77 kB
    assert len(page.encode()) < 1_000_000 and len(md.encode()) < 20_000
    assert "<script" not in page.lower()
    assert len(doc["simulations"]) == 2 and not doc.get("simulations_skipped")
    assert [len(s["final_distance"]) for s in doc["simulations"]] == [300, 300]
    assert "Closed loop not simulated." not in page
    assert "This model has families" in page  # no histograms, and why
    # DSCP envelope (+ the ones not passed), and per controller V_i and ‖u_i‖ as bands
    assert page.count("<svg") <= 2 + report_html.WORST_SHOWN + 2 * 2


@pytest.mark.slow  # shares the p = 300 report; test_report_page keeps a browser test by default
@pytest.mark.browser
def test_large_family_page_renders_in_headless_chromium(large):
    tmp, _, doc, page, _ = large
    res = probe_page(page, tmp)
    assert res["errors"] == [] and res["fetches"] == []
    assert res["svgs"] >= 1 and res["empty"] == 0
    assert res["kinds"] == 4
    bad = [c for c in doc["conditions"] if c["status"] not in ("proved", "passed")]
    assert res["rows"] == min(len(bad), report_html.LIST_CAP)
