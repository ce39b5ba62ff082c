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

from tr_forest.evaluation.episodes import EpisodeRecord, contact_summary


def failure_table(path: str | Path) -> dict:
    """One line of the table from a rollout ``metrics.json`` or an evaluation row file."""
    doc = json.loads(Path(path).read_text())
    if "episodes" not in doc:
        raise ValueError(f"{path}: not a rollout metrics.json or evaluation row file (no 'episodes')")
    if doc["episodes"] and not any("contacts" in e for e in doc["episodes"]):
        raise ValueError(f"{path}: its episodes have no contact records (written by older code): run it again")
    records = [EpisodeRecord.from_json(e) for e in doc["episodes"]]
    failures: dict[str, int] = {}
    for r in records:
        if r.failure:
            failures[r.failure] = failures.get(r.failure, 0) + 1
    contacts = contact_summary(records)
    return {
        "file": str(path),
        "row": doc.get("row", Path(path).parent.name),
        "map": doc.get("map", "?"),
        "episodes": len(records),
        "successes": sum(r.success for r in records),
        "collisions_per_episode": sum(r.collisions for r in records) / max(len(records), 1),
        "failures": dict(sorted(failures.items(), key=lambda kv: (-kv[1], kv[0]))),
        **contacts,
    }


def markdown(lines: list[dict]) -> str:
    out = ["| row | map | success | collisions/ep | failures | contacts (shown 1.5 m before) |",
           "|---|---|---|---|---|---|"]
    for d in lines:
        fails = ", ".join(f"{n} {k}" for k, n in d["failures"].items()) or "none"
        kinds = ", ".join(f"{n} {k}" for k, n in d["contact_kinds"].items()) or "none"
        shown = "" if d["contacts"] == 0 else f" ({d['contacts_shown_rate']:.0%})"
        out.append(f"| {d['row']} | {d['map']} | {d['successes']}/{d['episodes']} | {d['collisions_per_episode']:.2f} | "
                   f"{fails} | {kinds}{shown} |")
    return "\n".join(out)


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
