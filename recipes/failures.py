"""The failure-class table: how each episode that did not succeed ended, per row and map, with the contacts.

    python recipes/failures.py runs/rollout/<exp>/<time>/metrics.json [more metrics.json or row files ...]
    python recipes/failures.py results/eval/*.json --markdown

Reads `recipes/rollout.py`'s ``metrics.json`` and `recipes/evaluate.py`'s row files (both hold per-episode records
with ``failure`` and ``contacts``, see `tr_forest.evaluation.episodes`). Prints one line per file: episodes, successes,
collisions per episode, the count of each failure class ("stuck after log", "off_trail", ...), the contacts by
kind and the share of contacts a sensor showed 1.5 m before the robot reached them. ``--markdown`` prints a table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tr_forest.evaluation.episodes import failure_line
from tr_forest.reporting.report import failure_markdown as markdown


def failure_table(path: str | Path) -> dict:
    """One line of the table from a rollout ``metrics.json`` or an evaluation row file."""
    doc = json.loads(Path(path).read_text())
    return {"file": str(path), **failure_line(doc, default_row=Path(path).parent.name, name=str(path))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", help="rollout metrics.json or evaluation row files")
    parser.add_argument("--markdown", action="store_true", help="print a markdown table instead of JSON lines")
    args = parser.parse_args(argv)
    try:
        lines = [failure_table(f) for f in args.files]
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.markdown:
        print(markdown(lines))
    else:
        for line in lines:
            print(json.dumps(line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
