"""The experiment tables of docs/results.md, from the runs they quote.

A quoted run is kept as its digest (``minksort.experiments.report.digest``: the part of
``results.json`` the report's tables are made from, ~50 kB) in ``docs/data/experiments/NAME.json``,
with the command that made the run and the commit it ran on. results.md holds, between
``<!-- experiment.py NAME -->`` and ``<!-- end -->``, exactly what ``render NAME`` prints: the run's
report (``DIR/results.md`` without its figures and its per-lambda tables) with its headings moved
under results.md's.

    .venv/bin/python docs/tables/experiment.py digest runs/paper paper --command "..."
    .venv/bin/python docs/tables/experiment.py render paper

tests/test_doc_tables.py checks the blocks against ``render`` and each digest's configuration
against the preset of the same name today: when a preset changes, its run is stale and must be
made again (the test says which).
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

from minksort.experiments import report

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "docs" / "data" / "experiments"
#: results.md's experiment sections are at level 3: a report's "# title" becomes "####"
DEMOTE = 3


def digest_path(name: str) -> Path:
    return DATA / f"{name}.json"


def load(name: str) -> dict:
    path = digest_path(name)
    if not path.is_file():
        raise SystemExit(f"{path}: no digest of a run named {name!r} (make one with 'digest RUN {name}')")
    return json.loads(path.read_text())


def render(name: str) -> str:
    """The block results.md holds for the quoted run ``name``."""
    d = load(name)
    lines = []
    for line in report.report_markdown(d["results"], lambda_sweeps=False).rstrip("\n").split("\n"):
        lines.append("#" * DEMOTE + line if line.startswith("#") else line)
    head = f"Run: `{d['command']}` (commit {d['commit']})."
    return head + "\n\n" + "\n".join(lines)


def write_digest(run: Path, name: str, command: str, commit: str | None) -> Path:
    results = json.loads((run / "results.json").read_text())
    if commit is None:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                                text=True, check=True).stdout.strip()
    DATA.mkdir(parents=True, exist_ok=True)
    out = digest_path(name)
    doc = {"command": command, "commit": commit, "results": report.digest(results)}
    # one key per line and rounded nowhere: the tables print from these exact values
    out.write_text(json.dumps(doc, indent=0, sort_keys=True) + "\n")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    d = sub.add_parser("digest", help="keep a finished run's digest under docs/data/experiments/NAME.json")
    d.add_argument("run", type=Path)
    d.add_argument("name")
    d.add_argument("--command", required=True, help="the command that made the run, as results.md prints it")
    d.add_argument("--commit", help="the commit the run ran on (default: this checkout's HEAD)")
    r = sub.add_parser("render", help="print the block results.md holds for a quoted run")
    r.add_argument("name")
    a = ap.parse_args()
    if a.what == "digest":
        print(write_digest(a.run, a.name, a.command, a.commit))
    else:
        print(render(a.name))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
