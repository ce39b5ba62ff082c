"""The files of an evaluation (``recipes/evaluate.py``), which ``recipes/report.py`` reads.

* ``<row>_<map>.json``, one per row and map: ``summary`` (``evaluation.summarize``), ``episodes`` (one dict per
  episode: ``evaluation.records_to_json`` with its ``trajectory_xy``, plus ``episode``, ``seed`` and
  ``wall_s``), ``config`` (the row's resolved train_sac config), ``evaluate`` (the evaluation block),
  ``checkpoint``, ``config_from``, ``overrides``, ``doc``, ``notes``, ``command``, ``environment``
  (:func:`run_environment`) and ``format`` (:data:`FORMAT`);
* ``summary.csv``: one line per row and map, and one per row over all its maps (``map`` = ``all``), rebuilt from
  every row file of the directory after each evaluation (:func:`write_summary_csv`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import subprocess
import sys
from importlib import metadata
from pathlib import Path

from tr_forest.evaluation.episodes import EpisodeRecord, summarize
from tr_forest.io import save_text

FORMAT = "tr-forest evaluation 1"
ALL_MAPS = "all"
CSV_COLUMNS = ("row", "map", "episodes", "successes", "success_rate", "success_low", "success_high",
               "time_to_goal_s", "time_to_goal_std_s", "lateral_deviation_m", "lateral_deviation_std_m",
               "collisions_per_episode", "collisions_std", "reward_per_episode", "reward_std", "spl", "spl_std",
               "time_score", "time_score_std")
PACKAGES = ("torch", "torchrl", "tensordict", "numpy", "pybullet", "hydra-core", "omegaconf", "tr-forest")


def result_path(out_dir: str | Path, row: str, map_name: str) -> Path:
    return Path(out_dir) / f"{row}_{map_name}.json"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+uncommitted changes" if dirty else "")


def relative_to_cwd(path: str) -> str:
    """``path`` relative to the working directory when it lies inside it (committed files hold no machine's
    absolute paths), else as it is."""
    rel = os.path.relpath(path)
    return path if rel.startswith("..") else rel


def run_environment() -> dict:
    """Versions, code revision and hardware of this process: what a reader needs to reproduce a number."""
    versions = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"versions": versions, "git_commit": _git_commit(), "platform": platform.platform(),
            "cpu_model": _cpu_model(), "cpu_cores": os.cpu_count(), "python_executable": relative_to_cwd(sys.executable)}


def load_results(eval_dir: str | Path) -> dict[tuple[str, str], dict]:
    """The row files of ``eval_dir`` by (row, map); other JSON files there are left alone."""
    results = {}
    for path in sorted(Path(eval_dir).glob("*.json")):
        doc = json.loads(path.read_text())
        if isinstance(doc, dict) and doc.get("format") == FORMAT:
            results[(doc["row"], doc["map"])] = doc
    return results


def records_of(doc: dict) -> list[EpisodeRecord]:
    return [EpisodeRecord.from_json(e) for e in doc["episodes"]]


def pooled_summary(docs: list[dict]) -> dict:
    """The summary of the episodes of several row files (one row on several maps) taken together."""
    v_ref = {d["summary"].get("v_ref_mps") for d in docs}
    confidence = {d["summary"]["confidence"] for d in docs}
    if len(v_ref) != 1 or len(confidence) != 1:
        raise ValueError(f"row files to pool must share v_ref_mps and confidence, got {v_ref} and {confidence}")
    return summarize([r for d in docs for r in records_of(d)], v_ref.pop(), confidence.pop())


def summary_lines(results: dict[tuple[str, str], dict]) -> list[dict]:
    """One dict of :data:`CSV_COLUMNS` per row and map, then one per row over all its maps."""
    lines = []
    rows = sorted({row for row, _ in results})
    for row in rows:
        docs = [results[k] for k in sorted(results) if k[0] == row]
        pairs = [(d["map"], d["summary"]) for d in docs] + [(ALL_MAPS, pooled_summary(docs))]
        for map_name, s in pairs:
            low, high = s["success_interval"]
            line = {"row": row, "map": map_name, "success_low": low, "success_high": high}
            line.update({c: s.get(c) for c in CSV_COLUMNS if c not in line})
            lines.append(line)
    return lines


def write_summary_csv(results: dict[tuple[str, str], dict], path: str | Path) -> Path:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for line in summary_lines(results):
        writer.writerow({k: "" if v is None or (isinstance(v, float) and math.isnan(v)) else v  # no value: empty
                         for k, v in line.items()})
    return save_text(buf.getvalue(), path)
