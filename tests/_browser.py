"""Render a report page in headless Chromium and read what a probe script saw (browser tests).

The probe is injected into a *copy* of the page only: reports themselves carry no script.
"""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

PROBE = """<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message || e.type)), true);
window.addEventListener('load', () => {
  const svgs = [...document.querySelectorAll('svg')];
  const empty = svgs.filter(s => { const r = s.getBoundingClientRect();
    return !(r.width > 0 && r.height > 0 && s.querySelectorAll('path,use,rect,circle').length > 0); });
  const imgs = [...document.querySelectorAll('img')].filter(i => !(i.naturalWidth > 0));
  const p = document.createElement('pre'); p.id = '__probe';
  p.textContent = JSON.stringify({errors: window.__errors, svgs: svgs.length, empty: empty.length,
    badimgs: imgs.length,
    kinds: document.querySelectorAll('#kind-table tbody tr').length,
    height: document.documentElement.scrollHeight,
    after_title: (() => { const h = document.querySelector('h1'); let e = h && h.nextElementSibling;
      while (e && e.tagName === 'P') e = e.nextElementSibling; return e ? (e.id || e.tagName) : null; })(),
    rows: document.querySelectorAll('#verdict-table tbody tr').length,
    fetches: performance.getEntriesByType('resource').map(r => r.name)});
  document.body.appendChild(p);
});
</script>"""


def probe_page(page: str, tmp: Path, width: int | None = None) -> dict:
    """What the probe saw after Chromium loaded ``page``: errors, svgs, empty ones, bad images,
    rows of the verdict and kind tables, the page height, the id of the first element after the
    title and its paragraphs, fetches.  ``width``: the window width in pixels (Chromium's default
    otherwise).  Skips the test when Chromium is missing."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (needed to render index.html headless)")
    probed = tmp / "probed.html"
    probed.write_text(page.replace("<head>", "<head>" + PROBE, 1))
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           *([f"--window-size={width},900"] if width else []),
           f"--user-data-dir={tmp / 'profile'}", "--virtual-time-budget=5000", "--dump-dom",
           probed.as_uri()]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120).stdout
    m = re.search(r'<pre id="__probe">(.*?)</pre>', dom, re.S)
    assert m, f"probe did not run; chromium output starts {dom[:300]!r}"
    return json.loads(html.unescape(m.group(1)))
