"""The report of an evaluation: the paper's Tables 1-4 on our maps, the verdict on each of its claims, and how
every number was made, from the row files of ``recipes/evaluate.py`` (``tr_forest.evaluation.files``).

A row or map that was not evaluated is shown as missing, never filled in. A claim is judged on Wilson
intervals (``evaluation.summarize``):

| verdict | "A beats B" | "the success rate is p" |
|---|---|---|
| agree | A's interval lies above B's | p lies in our interval |
| disagree | A's interval lies below B's | p lies outside it (our rate higher or lower) |
| cannot tell | the intervals overlap, or a row is missing | a row is missing |
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path

from tr_forest.evaluation.files import ALL_MAPS, pooled_summary

AGREE, DISAGREE, CANNOT_TELL = "agree", "disagree", "cannot tell"
MISSING = "missing"


REPO_ROOT = Path(__file__).resolve().parents[2]


def shown_path(path) -> str:
    """A path as the report shows it: relative to the repository when inside it (the committed report names
    ``artifacts/...``, not one machine's checkout)."""
    p = Path(path)
    try:
        return str(p.resolve().relative_to(REPO_ROOT))
    except ValueError:
        return str(p)


# ------------------------------------------------------------------------------------------------- numbers
def row_summaries(results: dict, row: str, maps) -> dict:
    """The row's summary per map of ``maps`` (missing maps left out) and over them all (``ALL_MAPS``, only when
    every map is there: a pooled rate over some maps is not the overall rate)."""
    out = {m: results[(row, m)]["summary"] for m in maps if (row, m) in results}
    if out and len(out) == len(maps):
        out[ALL_MAPS] = pooled_summary([results[(row, m)] for m in maps])
    return out


def _num(x, digits: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def mean_std(s: Mapping, mean_key: str, std_key: str, digits: int = 2) -> str:
    m, sd = s.get(mean_key), s.get(std_key)
    if m is None or (isinstance(m, float) and math.isnan(m)):
        return "–"
    return f"{m:.{digits}f} ± {_num(sd, digits)}"


def success_cell(s: Mapping | None) -> str:
    if s is None:
        return MISSING
    lo, hi = s["success_interval"]
    return f"{s['successes']}/{s['episodes']} = {100 * s['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def metric_cells(s: Mapping | None) -> list[str]:
    """Time to goal, lateral deviation, collisions, reward, SPL and time score as mean ± std."""
    if s is None:
        return [MISSING] * 6
    return [mean_std(s, "time_to_goal_s", "time_to_goal_std_s", 1),
            mean_std(s, "lateral_deviation_m", "lateral_deviation_std_m", 3),
            mean_std(s, "collisions_per_episode", "collisions_std", 2),
            mean_std(s, "reward_per_episode", "reward_std", 1),
            mean_std(s, "spl", "spl_std", 3),
            mean_std(s, "time_score", "time_score_std", 3)]


METRIC_HEADERS = ["time to goal (s, successes)", "lateral deviation (m)", "collisions / episode",
                  "reward / episode", "SPL", "time score"]


def markdown_table(headers: list[str], lines: list[list[str]]) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(str(c) for c in line) + " |" for line in lines]
    return "\n".join(out)


# ------------------------------------------------------------------------------------------------- verdicts
def beats(a: Mapping | None, b: Mapping | None) -> str:
    """Whether the success rate of summary ``a`` beats ``b``'s, on their intervals (module docstring)."""
    if a is None or b is None:
        return CANNOT_TELL
    a_lo, a_hi = a["success_interval"]
    b_lo, b_hi = b["success_interval"]
    if a_lo > b_hi:
        return AGREE
    if a_hi < b_lo:
        return DISAGREE
    return CANNOT_TELL


def matches_rate(s: Mapping | None, p: float) -> str:
    if s is None:
        return CANNOT_TELL
    lo, hi = s["success_interval"]
    return AGREE if lo <= p <= hi else DISAGREE


def _rate(s: Mapping | None) -> str:
    if s is None:
        return MISSING
    lo, hi = s["success_interval"]
    return f"{100 * s['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def _why(verdict: str, *missing: str) -> str:
    gone = [m for m in missing if m]
    if gone:
        return f"{CANNOT_TELL} (not evaluated: {', '.join(gone)})"
    return f"{CANNOT_TELL} (intervals overlap)" if verdict == CANNOT_TELL else verdict


def claim_verdicts(results: dict, cfg: Mapping) -> list[dict]:
    """One dict per claim of ``cfg["claims"]``: ``claim``, ``paper``, ``ours``, ``verdict`` (agree / disagree /
    cannot tell) and ``text`` (the verdict with its reason)."""
    maps = list(cfg["maps"])
    claims = cfg["claims"]
    labels = cfg["labels"]
    full_row = claims["full_row"]
    summ = {row: row_summaries(results, row, maps) for row in {full_row, *claims["ablations"],
                                                                claims["vision_row"], claims["lidar_row"]}}

    def overall(row):
        return summ[row].get(ALL_MAPS)

    def gone(row, m=ALL_MAPS):
        if m in summ[row]:
            return None
        if m != ALL_MAPS:
            return f"{row} on map {m}"
        absent = [x for x in maps if x not in summ[row]]
        return row if len(absent) == len(maps) else f"{row} on map {', '.join(absent)}"

    out = []
    full = overall(full_row)
    v = matches_rate(full, claims["paper_full_success"])
    text = _why(v, gone(full_row))
    if v == DISAGREE:
        text += f" (our rate is {'higher' if full['success_rate'] > claims['paper_full_success'] else 'lower'})"
    out.append({"claim": f"{labels[full_row]}: {100 * claims['paper_full_success']:.1f} % success",
                "paper": f"{100 * claims['paper_full_success']:.1f} %", "ours": _rate(full), "verdict": v,
                "text": text})
    ablation_verdicts = []
    for row, paper_rate in claims["ablations"].items():
        v = beats(full, overall(row))
        ablation_verdicts.append(v)
        out.append({"claim": f"{labels[full_row]} beats {labels[row]}",
                    "paper": f"{100 * claims['paper_full_success']:.1f} % vs {100 * paper_rate:.1f} %",
                    "ours": f"{_rate(full)} vs {_rate(overall(row))}", "verdict": v,
                    "text": _why(v, gone(full_row), gone(row))})
    every = (DISAGREE if DISAGREE in ablation_verdicts
             else AGREE if all(v == AGREE for v in ablation_verdicts) else CANNOT_TELL)
    missing_any = [gone(r) for r in [full_row, *claims["ablations"]]]
    out.append({"claim": f"{labels[full_row]} beats every ablation", "paper": "yes",
                "ours": ", ".join(f"{labels[r]}: {v}" for r, v in zip(claims["ablations"], ablation_verdicts)),
                "verdict": every,
                "text": every if every != CANNOT_TELL else _why(every, *missing_any)})
    vision, lidar = claims["vision_row"], claims["lidar_row"]
    for m, winner, loser, what in ((claims["fork_map"], vision, lidar, "vision wins at forks"),
                                   (claims["rugged_map"], lidar, vision, "LiDAR wins on rugged ground")):
        a, b = summ[winner].get(m), summ[loser].get(m)
        v = beats(a, b)
        out.append({"claim": f"{what} (map {m}: {labels[winner]} beats {labels[loser]})", "paper": "yes",
                    "ours": f"{_rate(a)} vs {_rate(b)}", "verdict": v,
                    "text": _why(v, gone(winner, m), gone(loser, m))})
    return out


def target_checks(results: dict, cfg: Mapping) -> list[list[str]]:
    """The issue's targets for the full system, per map: success, collisions and lateral deviation."""
    t = cfg["targets"]
    full = row_summaries(results, cfg["claims"]["full_row"], cfg["maps"])
    lines = []
    for m in cfg["maps"]:
        s = full.get(m)
        if s is None:
            lines.append([m, MISSING, MISSING, MISSING])
            continue
        checks = [(f"{100 * s['success_rate']:.1f} %", s["success_rate"] >= t["success"]),
                  (f"{s['collisions_per_episode']:.2f}",
                   s["collisions_per_episode"] <= t["collisions_per_episode"]),
                  (f"{s['lateral_deviation_m']:.3f} m", s["lateral_deviation_m"] <= t["lateral_deviation_m"])]
        lines.append([m, *(f"{value} ({'met' if ok else 'not met'})" for value, ok in checks)])
    return lines


def target_beats(results: dict, cfg: Mapping) -> list[str]:
    """The issue's target "on map ``beats_on_map`` the full system beats each of ``beats_rows`` outside the
    intervals", one sentence per row."""
    t, full_row = cfg["targets"], cfg["claims"]["full_row"]
    m = t["beats_on_map"]
    full = row_summaries(results, full_row, [m]).get(m)
    out = []
    for row in t["beats_rows"]:
        other = row_summaries(results, row, [m]).get(m)
        v = beats(full, other)
        text = _why(v, None if full else f"{full_row} on map {m}", None if other else f"{row} on map {m}")
        out.append(f"Map {m}, {cfg['labels'][full_row]} beats {cfg['labels'][row]} outside the intervals "
                   f"({_rate(full)} vs {_rate(other)}): {'met' if v == AGREE else 'not met'} ({text}).")
    return out


# ------------------------------------------------------------------------------------------------- tables
def table1(results: dict, cfg: Mapping) -> str:
    """The full system per map and over all maps."""
    row = cfg["claims"]["full_row"]
    summ = row_summaries(results, row, cfg["maps"])
    lines = [[m, success_cell(summ.get(m)), *metric_cells(summ.get(m))] for m in [*cfg["maps"], ALL_MAPS]]
    return markdown_table(["map", "success [95 % interval]", *METRIC_HEADERS], lines)


def segmentation_iou(cfg: Mapping, segmenter: str) -> str:
    """The test-split IoU of a perception option, from the file ``cfg["segmentation_iou"]`` names for it."""
    src = cfg["segmentation_iou"].get(segmenter)
    if src is None:
        return "–"
    if "value" in src:
        return f"{src['value']:.3f} ({src['note']})"
    path = Path(src["file"])
    if not path.is_file():
        return f"– ({path} missing)"
    node = json.loads(path.read_text())
    for key in src["key"].split("."):
        node = node[key]
    return f"{node:.3f}"


def _segmenter_of(results: dict, row: str, maps) -> str | None:
    for m in maps:
        if (row, m) in results:
            return results[(row, m)]["config"]["perception"]["segmenter"]
    return None


def table2(results: dict, cfg: Mapping) -> str:
    """The ablations with the segmentation IoU of their perception option."""
    maps = list(cfg["maps"])
    lines = []
    for row in cfg["table2_rows"]:
        summ = row_summaries(results, row, maps)
        seg = _segmenter_of(results, row, maps)
        lines.append([cfg["labels"][row], seg or MISSING, segmentation_iou(cfg, seg) if seg else MISSING,
                      *[_rate(summ.get(m)) for m in maps], success_cell(summ.get(ALL_MAPS)),
                      *metric_cells(summ.get(ALL_MAPS))[1:3]])
    return markdown_table(["row", "segmenter", "segmentation IoU (test split)", *[f"success map {m}" for m in maps],
                           "success, all maps", *METRIC_HEADERS[1:3]], lines)


def table3(results: dict, cfg: Mapping) -> str:
    """Success per map of the comparisons."""
    maps = list(cfg["maps"])
    lines = []
    for row in cfg["comparison_rows"]:
        summ = row_summaries(results, row, maps)
        lines.append([cfg["labels"][row], *[success_cell(summ.get(m)) for m in [*maps, ALL_MAPS]]])
    return markdown_table(["row", *[f"map {m}" for m in maps], "all maps"], lines)


def table4(results: dict, cfg: Mapping) -> str:
    """The aggregate metrics of the comparisons, over all maps."""
    lines = []
    for row in cfg["comparison_rows"]:
        s = row_summaries(results, row, cfg["maps"]).get(ALL_MAPS)
        seg = _segmenter_of(results, row, cfg["maps"]) or MISSING
        lines.append([cfg["labels"][row], seg, success_cell(s), *metric_cells(s)])
    return markdown_table(["row", "segmenter", "success [95 % interval]", *METRIC_HEADERS], lines)


def timing_table(results: dict, cfg: Mapping) -> str:
    """Wall and CPU seconds per episode of each row and map, for planning longer runs."""
    lines = []
    for (row, m), doc in sorted(results.items()):
        eps = doc["episodes"]
        wall = [e.get("wall_s") for e in eps if e.get("wall_s") is not None]
        cpu = [e.get("cpu_s") for e in eps if e.get("cpu_s") is not None]
        seg = doc["config"]["perception"]["segmenter"]
        lines.append([row, m, seg, len(eps), _num(sum(wall) / len(wall), 1) if wall else "–",
                      _num(sum(cpu) / len(cpu), 1) if cpu else "–", doc.get("workers", "–")])
    return markdown_table(["row", "map", "segmenter", "episodes", "wall s / episode", "CPU s / episode", "workers"],
                          lines)


# ------------------------------------------------------------------------------------------------- the report
def _reproduction(results: dict, cfg: Mapping) -> list[str]:
    """The commands, seeds, versions and hardware of the row files."""
    lines = ["## How the numbers were made", ""]
    commands: dict[str, list[str]] = {}
    for (row, m), doc in sorted(results.items()):
        earlier = doc.get("extends")  # a file extended by evaluate.resume: its first episodes came from another run
        if earlier:
            n, total = earlier["episodes"], len(doc["episodes"])
            commands.setdefault(earlier["command"], []).append(f"{row}/{m} (episodes 0-{n - 1})")
            commands.setdefault(doc["command"], []).append(f"{row}/{m} (episodes {n}-{total - 1})")
        else:
            commands.setdefault(doc["command"], []).append(f"{row}/{m}")
    lines.append("Commands (run from the repository root), with the row files each wrote:")
    lines.append("")
    for command, cells in commands.items():
        lines += ["```bash", command, "```", f"wrote {', '.join(cells)}", ""]
    seeds = sorted({(doc["seed"], doc["evaluate"]["world_seed_first"], len(doc["world_seeds"]))
                    for doc in results.values()})
    for seed, first, n in seeds:
        lines.append(f"- seed {seed}: worlds {first}..{first + n - 1} (episode i of every map drives world "
                     f"{first} + i, the same for every row); each episode's env, torch, numpy and Python seed is "
                     f"`SeedSequence([{seed}, i, *map name bytes])` (`tr_forest.evaluation.runs.episode_seed`), so "
                     "the results do not depend on the worker count.")
    envs = {json.dumps(d["environment"], sort_keys=True) for doc in results.values()
            for d in (doc, doc.get("extends") or {}) if d.get("environment")}
    for env in sorted(envs):
        e = json.loads(env)
        versions = ", ".join(f"{k} {v}" for k, v in e["versions"].items())
        lines.append(f"- code {e['git_commit']}; {versions}; {e['cpu_model']}, {e['cpu_cores']} cores; "
                     f"{e['platform']}")
    lines += ["", "Wall and CPU time per episode (the CPU column is what a run costs on an idle core):", "",
              timing_table(results, cfg), ""]
    return lines


def _rows_section(results: dict, cfg: Mapping) -> list[str]:
    lines = ["## The rows", ""]
    by_checkpoint: dict[str, list[str]] = {}
    for (row, _), doc in sorted(results.items()):
        if doc["checkpoint"] and row not in by_checkpoint.get(doc["checkpoint"], []):
            by_checkpoint.setdefault(doc["checkpoint"], []).append(row)
    for row, label in cfg["labels"].items():
        docs = [results[(row, m)] for m in cfg["maps"] if (row, m) in results]
        if not docs:
            lines.append(f"- **{label}** (`{row}`): {MISSING} (not evaluated)")
            continue
        d = docs[0]
        maps_done = [doc["map"] for doc in docs]
        absent = [m for m in cfg["maps"] if m not in maps_done]
        parts = [d["doc"],
                 f"maps {', '.join(maps_done)}" + (f" ({MISSING}: {', '.join(absent)})" if absent else ""),
                 f"overrides `{' '.join(d['overrides'] + d.get('command_line_overrides', []))}`"]
        if d["checkpoint"]:
            parts.append(f"checkpoint `{shown_path(d['checkpoint'])}`")
            shared = [r for r in by_checkpoint[d["checkpoint"]] if r != row]
            if shared:
                parts.append(f"the same trained policy as {', '.join(shared)} (reused, not retrained)")
        own_config = d["checkpoint"] and Path(d["config_from"] or "").parent == Path(d["checkpoint"]).parent
        if d["config_from"] and not own_config:
            parts.append(f"policy blocks from `{shown_path(d['config_from'])}`")
        notes = sorted({n for doc in docs for n in doc.get("notes", [])})
        if notes:
            parts.append("notes: " + "; ".join(notes))
        lines.append(f"- **{label}** (`{row}`): " + "; ".join(parts))
    return [*lines, ""]


def build_report(results: dict, cfg: Mapping, report_path: Path, command: str, figures: dict | None = None) -> dict:
    """The markdown of REPORT.md (``"markdown"``) and each table on its own (``"table1"`` ... ``"claims"``).
    ``figures``: what ``tr_forest.reporting.figures`` drew (``trajectories``, ``training_curves``,
    ``segmentation``), linked relative to ``report_path``."""
    figures = figures or {}
    verdicts = claim_verdicts(results, cfg)
    claims_md = markdown_table(["claim", "paper", "ours (success [95 % interval])", "verdict"],
                               [[v["claim"], v["paper"], v["ours"], v["text"]] for v in verdicts])
    tables = {"table1": table1(results, cfg), "table2": table2(results, cfg), "table3": table3(results, cfg),
              "table4": table4(results, cfg), "claims": claims_md}
    full_label = cfg["labels"][cfg["claims"]["full_row"]]
    v_refs = sorted({doc["summary"].get("v_ref_mps") for doc in results.values()} - {None})
    md = ["# Evaluation report", "",
          (f"Written by `{command}` from {len(results)} row files of `recipes/evaluate.py`. Success: the goal "
          "reached with zero collisions. Rates come with their Wilson 95 % interval; other metrics are mean ± std "
          "over episodes (time to goal over successful episodes only; lateral deviation to the true route "
          "centerline, its mean pooled over all steps). SPL = S · ℓ / max(ℓ, p) (ℓ the true route from start to "
          "goal, p the path driven); time score = S · (ℓ / v_ref) / clip(t, 2ℓ / v_ref, 8ℓ / v_ref) with v_ref "
          f"= {', '.join(f'{v:g}' for v in v_refs) or '–'} m/s. Rows or maps not evaluated are marked "
          f"{MISSING}."), "",
          "## The paper's claims", "",
          ("Agree: our interval agrees with the claim; disagree: it contradicts it; cannot tell: the intervals "
           "overlap (or a row is missing)."), "", claims_md, "",
          (f"Targets for {full_label}: success ≥ {100 * cfg['targets']['success']:.0f} %, collisions ≤ "
          f"{cfg['targets']['collisions_per_episode']} per episode, lateral deviation ≤ "
          f"{cfg['targets']['lateral_deviation_m']} m, on each map:"), "",
          markdown_table(["map", "success", "collisions / episode", "lateral deviation"],
                         target_checks(results, cfg)),
          "", *(f"- {line}" for line in target_beats(results, cfg)),
          "", f"## Table 1: {full_label} per map", "", tables["table1"], "",
          "## Table 2: ablations", "", tables["table2"], "",
          "## Table 3: comparisons, success per map", "", tables["table3"], "",
          "## Table 4: comparisons, aggregate metrics over all maps", "", tables["table4"], ""]
    md += ["## Figures", ""]

    def rel(path) -> str:
        return os.path.relpath(path, report_path.parent)

    for m, path, seed, drawn in figures.get("trajectories", []):
        md += [f"Fig. 5, map {m}: every row on world {seed} ({', '.join(drawn)}).", "",
               f"![map {m}]({rel(path)})", ""]
    for rows, image, converged, run_dir, to_90 in figures.get("training_curves", []):
        conv = f"converged at {converged} frames" if converged is not None else "no convergence point recorded"
        if isinstance(to_90, Mapping):
            conv += "; frames to 90 % success: " + ", ".join(f"{k} {v if v is not None else 'not reached'}"
                                                             for k, v in to_90.items())
        shown = f"![training curve of {run_dir.name}]({image})" if image else "(no training curve or history.json)"
        md += [f"Fig. 6, training of `{shown_path(run_dir)}` (rows {', '.join(rows)}): {conv}.", "", shown, ""]
    seg = figures.get("segmentation")
    if seg:
        path, ious = seg
        per_map = "; ".join(f"map {m}: " + ", ".join(f"{k} {v:.2f}" for k, v in d.items()) for m, d in ious.items())
        md += [f"Fig. 4: segmentation of the first frame of the first world of each map (per-frame IoU {per_map}).",
               "", f"![segmentation examples]({rel(path)})", ""]
    md += _rows_section(results, cfg)
    md += _reproduction(results, cfg)
    return {**tables, "markdown": "\n".join(md) + "\n", "verdicts": verdicts}
