"""The page a reviewer reads: theorem verdicts first, a cause and a fix for every falsified kind,
no Python repr or traceback, every figure drawn — on the robots (rendered afresh from the
committed report's check, without re-running it) and on the committed report itself."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from _browser import probe_page
from test_report import TINY

from certify import check as run_check
from certify.conditions.base import CheckSettings
from certify.errors import UsageError
from certify.model.loader import load_model, loads_model
from certify.report.build import build_report, write_report
from certify.report.document import check_from_document, read_check

ROOT = Path(__file__).parent.parent
COMMITTED = ROOT / "reports" / "robots"
#: the robots page before the page was reorganised around the theorems (1300 px wide window)
HEIGHT_BEFORE = 35806
#: what a page must never show: a traceback, an exception name, a Python dict/list/numpy repr
REPRS = re.compile(r"Traceback|ValueError|TypeError|KeyError|\{&#x27;|\{'|np\.float64|array\("
                   r"|\[\s*-?\d+\.\d+\s+-?\d")


@pytest.fixture(scope="module")
def robots(tmp_path_factory):
    """The robots page rendered from the committed result.json (no simulations, no histograms)."""
    out = tmp_path_factory.mktemp("robots")
    model = load_model(str(ROOT / "models" / "robots.toml"), {})
    check = read_check(COMMITTED / "result.json")
    data = build_report(model, out, CheckSettings(samples=2000, seed=0), "certify report (test)", check=check,
                        simulations=[], histograms=False)
    return data, (out / "index.html").read_text(), (out / "summary.md").read_text(), json.loads(
        (out / "result.json").read_text())


def _assert_reads_well(page: str, doc: dict) -> None:
    # the theorem verdicts come right after the title
    head = page.split("</h1>", 1)[1]
    assert re.match(r"<p>[^<]*</p>\s*<section class=\"top\" id=\"theorems\">", head), head[:200]
    for t in doc["theorems"]:
        assert f"<b>{t['theorem']}</b>" in page and f"<b>{t['verdict']}</b>" in page
    # every falsified kind has its cause and fix, generated for it
    falsified = {c["kind"] for c in doc["conditions"] if c["status"] == "falsified"}
    covered = {f["kind"] for f in doc["findings"] if f["status"] == "falsified"}
    assert falsified == covered
    for f in doc["findings"]:
        block = page.split(f'id="f-{f["key"]}"', 1)[1].split("</div>", 1)[0]
        assert "<b>Cause.</b>" in block and "<b>Fix.</b>" in block
    assert not REPRS.search(page), REPRS.search(page).group(0)


def test_robots_page_reads_well(robots):
    data, page, _, doc = robots
    _assert_reads_well(page, doc)
    verdicts = [t["verdict"] for t in doc["theorems"]]
    assert verdicts == ["not supported", "supported on samples", "not supported"]
    # every falsified or inconclusive condition links to its card
    for c in data.check.conditions:
        if c.status in ("falsified", "inconclusive"):
            assert f'id="c-{c.id}"' in page and f'href="#c-{c.id}"' in page
    # one sign convention: DSCP shows its effort, never a negative number for a passed condition
    assert "effort 7.098" in page
    # proved rows do not end on what sampling alone could not show
    row = page.split("<td>mcbf.decrease[r1_o1]</td>", 1)[1].split("</tr>", 1)[0]
    assert "before the proof settled it" in row and row.index("proved: ") < row.index("none reached it")


def test_summary_mirrors_theorems_and_findings(robots):
    _, _, md, doc = robots
    head = md.split("## Conditions", 1)[0]
    for t in doc["theorems"]:
        assert f"**{t['verdict']}**" in head and t["theorem"] in head
    for f in doc["findings"]:
        assert f["cause"] in head and f["fix"] in head


@pytest.mark.browser
def test_robots_page_in_headless_chromium(robots, tmp_path):
    _, page, _, _ = robots
    res = probe_page(page, tmp_path, width=1300)
    assert res["errors"] == [] and res["fetches"] == []
    assert res["after_title"] == "theorems"
    assert res["svgs"] >= 5 and res["empty"] == 0


@pytest.mark.skipif(not (COMMITTED / "index.html").is_file(), reason="no committed robots report")
def test_committed_robots_report_reads_well():
    page = (COMMITTED / "index.html").read_text()
    doc = json.loads((COMMITTED / "result.json").read_text())
    _assert_reads_well(page, doc)
    assert len(page.encode()) < 1_500_000
    assert "<script" not in page.lower()


@pytest.mark.browser
@pytest.mark.skipif(not (COMMITTED / "index.html").is_file(), reason="no committed robots report")
def test_committed_robots_report_height(tmp_path):
    """A third of the height the page had before, at the same content, every figure drawn."""
    res = probe_page((COMMITTED / "index.html").read_text(), tmp_path, width=1300)
    assert res["errors"] == [] and res["fetches"] == [] and res["empty"] == 0
    assert res["after_title"] == "theorems"
    assert res["height"] <= HEIGHT_BEFORE / 3, res["height"]


def test_write_report_renders_a_saved_check(tmp_path):
    """A saved ``certify check --json`` is rendered without checking again — but only on its model."""
    model = loads_model(TINY)
    settings = CheckSettings(samples=20, seed=3, search_iterations=20)
    saved = check_from_document(json.loads(json.dumps(run_check(model, settings).to_json())))
    data = write_report(model, tmp_path / "a", settings, check=saved, simulate="no")
    assert data.check is saved and "check" not in data.timings
    assert 'id="theorems"' in (tmp_path / "a" / "index.html").read_text()
    with pytest.raises(UsageError, match="is not of model 'tiny_disc'"):
        write_report(model, tmp_path / "b", settings, check=read_check(COMMITTED / "result.json"))
