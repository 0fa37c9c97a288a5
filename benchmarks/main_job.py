"""The main job's wall times: ``certify check models/robots.toml`` and ``certify report``, baseline
against the current checkout, in one run, and the documents compared.

Wall and CPU seconds (the process and its worker processes) are printed: on a shared machine
the CPU figure moves less with the load.  Each command runs in a fresh process from each
checkout, in turns (baseline, current with an empty code cache, current again with the cache it
just filled, and current with ``--jobs 1``: no worker processes, the slower path), so the load of
a shared machine falls on all alike.  ``certify report`` prints its stage times on stderr; they
are parsed and printed per run.

The current checkout's documents must be byte-identical to each other except timing — fast
paths (workers, the code cache, the simulations run beside the check) against the slower ones:
the ``certify check --json`` document (without its ``timing`` key), and the report's
``result.json`` (without ``wall_s``), ``index.html`` and ``summary.md`` (with the simulations'
wall-time cells blanked).  Against the baseline only the verdicts must agree, or a ``passed``
become ``proved`` (a faster check may settle by an exact argument what it sampled before, and
word its evidence differently); the conditions whose documents differ are counted.  A failure
is printed and the script exits with status 1.

Run: python benchmarks/main_job.py [--baseline PATH | --baseline-rev REV] [--skip-report]
(default: a temporary worktree of the revision below).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: main at the start of the session that put proofs before projections and forked the workers
DEFAULT_BASELINE = "d5b5d51"
MODEL = "models/robots.toml"


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)  # every reaped descendant: workers included
    return r.ru_utime + r.ru_stime


def _run(checkout: Path, argv: list[str], env_extra: dict[str, str]) -> tuple[float, float, str]:
    """``(wall s, CPU s of the process and its workers, stderr)`` of one ``certify`` command."""
    env = {**os.environ, "PYTHONPATH": str(checkout), **env_extra}
    t0, c0 = time.perf_counter(), _cpu()
    p = subprocess.run([sys.executable, "-m", "certify", *argv], cwd=checkout, env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    if p.returncode not in (0, 1, 3):
        raise SystemExit(f"{checkout}: certify {' '.join(argv)} exited {p.returncode}:\n{p.stderr[-2000:]}")
    return wall, cpu, p.stderr


def _stages(stderr: str) -> str:
    m = re.search(r"stage times (.*)", stderr)
    return m.group(1).strip() if m else ""


def _check_doc(path: Path) -> str:
    d = json.loads(path.read_text())
    d.pop("timing", None)
    return json.dumps(d, sort_keys=True, ensure_ascii=False)


def _drop_wall(x):
    if isinstance(x, dict):
        return {k: _drop_wall(v) for k, v in x.items() if k != "wall_s"}
    if isinstance(x, list):
        return [_drop_wall(v) for v in x]
    return x


def _report_docs(out: Path) -> dict[str, str]:
    """The three files with their wall times blanked (the simulations' ``wall_s`` and ms/step)."""
    sys.path.insert(0, str(ROOT))
    from certify.report.html import _num  # the page's own number format

    res = json.loads((out / "result.json").read_text())
    html = (out / "index.html").read_text()
    md = (out / "summary.md").read_text()
    for s in res.get("simulations", []):
        w, steps = float(s["wall_s"]), max(int(s["steps"]), 1)
        html = html.replace(f"<td>{_num(w)}</td><td>{_num(1e3 * w / steps)}</td>", "<td>WALL</td><td>MS</td>")
        md = md.replace(f"| {_num(w)} | {_num(1e3 * w / steps)} |", "| WALL | MS |")
    return {"result.json": json.dumps(_drop_wall(res), sort_keys=True, ensure_ascii=False),
            "index.html": html, "summary.md": md}


def _compare_checks(docs: dict[str, str]) -> bool:
    """The current paths byte for byte against each other; the baseline by verdicts (module
    docstring).  Prints what it finds; False on a failure."""
    ok = True
    ref = docs["current, --jobs 1"]
    for name, text in docs.items():
        if name != "baseline" and text != ref:
            ok = False
            print(f"DIFFERENT check document: {name} (against the current --jobs 1 document)")
    if ok:
        print("current check documents byte-identical on every path (timing dropped)")
    base = {c["id"]: c for c in json.loads(docs["baseline"])["conditions"]}
    cur = {c["id"]: c for c in json.loads(ref)["conditions"]}
    return _compare_verdicts(base, cur) and ok


def _compare_verdicts(base: dict[str, dict], cur: dict[str, dict]) -> bool:
    """The baseline's verdicts against the current ones: the same, or ``passed`` become ``proved``
    (an exact argument now settles what sampling did); anything else is a failure."""
    changed = {k: (base[k]["status"], cur[k]["status"]) for k in cur
               if k not in base or base[k]["status"] != cur[k]["status"]}
    changed |= {k: (base[k]["status"], None) for k in base if k not in cur}
    up = sorted(k for k, (b, c) in changed.items() if (b, c) == ("passed", "proved"))
    bad = {k: v for k, v in changed.items() if k not in up}
    for k, (b, c) in sorted(bad.items()):
        print(f"DIFFERENT verdict {k}: {b} (baseline) -> {c}")
    n = sum(json.dumps(base[k], sort_keys=True) != json.dumps(cur[k], sort_keys=True)
            for k in cur if k in base)
    print(f"baseline: {len(cur) - len(changed)} of {len(cur)} verdicts the same, {len(up)} passed -> proved"
          f"{' (' + ', '.join(up) + ')' if up else ''}; {n} condition documents differ in their words")
    return not bad


def _load() -> str:
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:  # pragma: no cover
        return "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default=None, help="an existing checkout to compare against")
    ap.add_argument("--baseline-rev", default=DEFAULT_BASELINE)
    ap.add_argument("--skip-report", action="store_true", help="time certify check only")
    args = ap.parse_args()
    ok = True
    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        made = args.baseline is None
        base = Path(args.baseline) if args.baseline else tmp / "baseline"
        if made:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base),
                            args.baseline_rev], check=True, capture_output=True)
        try:
            c1 = {"CERTIFY_CACHE_DIR": str(tmp / "c1")}
            runs = [("baseline", base, {}, []), ("current, empty cache", ROOT, c1, []),
                    ("current, warm cache", ROOT, c1, []), ("current, --jobs 1", ROOT, c1, ["--jobs", "1"])]
            print(f"# certify check {MODEL} (default --jobs auto); load average at start {_load()}")
            docs = {}
            for k, (name, co, env, extra) in enumerate(runs):
                out = tmp / f"check{k}.json"
                wall, cpu, _ = _run(co, ["check", MODEL, "--json", str(out), *extra], env)
                docs[name] = _check_doc(out)
                print(f"{name:22s} check  {wall:7.1f} s wall, {cpu:7.1f} s CPU   (load {_load()})",
                      flush=True)
            ok &= _compare_checks(docs)
            if not args.skip_report:
                c2 = {"CERTIFY_CACHE_DIR": str(tmp / "c2")}
                runs = [(n, co, c2 if co == ROOT else env, extra) for n, co, env, extra in runs]
                print(f"# certify report (the robots shipped in the package); load average {_load()}")
                pages = {}
                for name, co, env, extra in runs:
                    out = tmp / "report"  # one path for all: the page prints the command line
                    wall, cpu, err = _run(co, ["report", "--out", str(out), *extra], env)
                    pages[name] = _report_docs(out)
                    shutil.rmtree(out)
                    print(f"{name:22s} report {wall:7.1f} s wall, {cpu:7.1f} s CPU   "
                          f"stages: {_stages(err)}   (load {_load()})", flush=True)
                ref = pages["current, --jobs 1"]
                same = True
                for name, files in pages.items():
                    for f, text in files.items():
                        if name != "baseline" and text != ref[f]:
                            same = ok = False
                            print(f"DIFFERENT report {f}: {name} (against the current --jobs 1 report)")
                if same:
                    print("current report documents byte-identical on every path (wall times blanked)")
                base_c, cur_c = ({c["id"]: c for c in json.loads(p["result.json"])["conditions"]}
                                 for p in (pages["baseline"], ref))
                ok &= _compare_verdicts(base_c, cur_c)
        finally:
            if made:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                               check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
