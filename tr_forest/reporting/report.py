"""The report of an evaluation: the paper's Tables 1-4 on our maps, each of its claims beside ours with a verdict
(``tr_forest.reporting.paper``), the failure classes, and how every number was made, from the row files of
``recipes/evaluate.py`` (``tr_forest.evaluation.files``).

A row or map that was not evaluated is shown as missing, never filled in. Every row file must come from one code
revision (``report.require_one_commit``): a report of rows run on different code is refused, naming the files
that differ, because a comparison between them says nothing about today's code.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path

from tr_forest import validation as V
from tr_forest.evaluation.aggregate import outcomes_from_rows, seed_summary
from tr_forest.evaluation.episodes import failure_line
from tr_forest.evaluation.files import ALL_MAPS, pooled_summary
from tr_forest.reporting import paper as P
from tr_forest.reporting.paper import AGREE, MISSING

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
    """Our target "on map ``beats_on_map`` the full system beats each of ``beats_rows`` outside the intervals",
    one sentence per row."""
    t, full_row = cfg["targets"], cfg["claims"]["full_row"]
    m, conf = t["beats_on_map"], cfg["confidence"]
    full = P.estimate(results, full_row, m, "success", [m], conf)
    out = []
    for row in t["beats_rows"]:
        other = P.estimate(results, row, m, "success", [m], conf)
        v = P.better(full, other)
        out.append(f"Map {m}, {cfg['labels'][full_row]} beats {cfg['labels'][row]} outside the intervals "
                   f"({full.text if full else MISSING} vs {other.text if other else MISSING}): "
                   f"{'met' if v == AGREE else 'not met'} ({v}).")
    return out


def check_one_commit(results: dict, required: bool) -> str | None:
    """The code revision every row file (and every file one extends) was made with; with ``required``, a
    ValueError naming the files of each revision when there are several."""
    by_commit: dict[str, list[str]] = {}
    for (row, m), doc in sorted(results.items()):
        for d in (doc, doc.get("extends") or {}):
            if d.get("environment"):
                by_commit.setdefault(str(d["environment"].get("git_commit")), []).append(f"{row}_{m}.json")
    if len(by_commit) <= 1:
        return next(iter(by_commit), None)
    if required:
        listing = "; ".join(f"{c}: {', '.join(sorted(set(files)))}" for c, files in by_commit.items())
        raise ValueError(f"the row files come from {len(by_commit)} code revisions ({listing}); re-run the older "
                         "rows on one commit (recipes/evaluate.py evaluate.overwrite=true), or set "
                         "report.require_one_commit=false for a draft")
    return None


# ------------------------------------------------------------------------------------------------- tables
def check_seeds_block(cfg: Mapping) -> dict:
    """``cfg["seeds"]`` (absent: none), checked: a mapping of names to non-empty lists of distinct row names; with
    any entry, ``seed_bootstrap.reps`` >= 1, ``seed_bootstrap.seed`` >= 0 and ``targets.worst_seed_success`` in
    [0, 1]. A ConfigError (a ValueError) names the key and what is allowed."""
    seeds = cfg.get("seeds") or {}
    if not isinstance(seeds, Mapping):
        raise V.ConfigError(f"report.seeds must be a mapping of names to lists of seed rows, got {seeds!r}")
    for name, rows in seeds.items():
        if not isinstance(rows, list | tuple) or not rows or not all(isinstance(r, str) for r in rows) \
                or len(set(rows)) != len(rows):
            raise V.ConfigError(f"report.seeds.{name} must be a non-empty list of distinct row names (one per "
                                f"training seed), got {rows!r}")
    if seeds:
        V.check_int("report.seed_bootstrap.reps", cfg["seed_bootstrap"]["reps"], low=1)
        V.check_int("report.seed_bootstrap.seed", cfg["seed_bootstrap"]["seed"], low=0)
        V.check_probability("report.targets.worst_seed_success", cfg["targets"]["worst_seed_success"])
    return dict(seeds)


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def _mean_std_pct(mean: float, std: float | None) -> str:
    return f"{_pct(mean)} ± {_pct(std)} %"


def seed_table(results: dict, cfg: Mapping, name: str, rows: list[str]) -> str:
    """One entry of ``cfg["seeds"]``: a line per seed row (success per map, pooled, collisions per episode pooled),
    the mean ± sample std across the seeds with every map, the IQM over seeds × maps with its stratified bootstrap
    interval (``tr_forest.evaluation.aggregate``) and the worst seed's pooled success against our target
    ``cfg["targets"]["worst_seed_success"]``. Seed rows without a row file on every map are named, not counted."""
    maps = list(cfg["maps"])
    label = cfg["labels"].get(name, name)
    outcomes, missing = outcomes_from_rows(results, rows, maps)
    lines = []
    for row in rows:
        summ = row_summaries(results, row, maps)
        cells = [f"{summ[m]['successes']}/{summ[m]['episodes']} = {100 * summ[m]['success_rate']:.1f} %"
                 if m in summ else MISSING for m in [*maps, ALL_MAPS]]
        pooled = summ.get(ALL_MAPS)
        lines.append([f"`{row}`", *cells, f"{pooled['collisions_per_episode']:.2f}" if pooled else MISSING])
    target = cfg["targets"]["worst_seed_success"]
    headers = ["seed row", *[f"map {m}" for m in maps], "all maps", "collisions / episode (all maps)"]
    out = [f"### {label} (`{name}`): {len(rows)} training seeds", ""]
    if not outcomes:
        return "\n".join([*out, markdown_table(headers, lines), "",
                          (f"- Missing row files: {', '.join(missing)}. No seed has a row file on every map: "
                           "no figures across seeds."), ""])
    b = cfg["seed_bootstrap"]
    s = seed_summary(outcomes, reps=b["reps"], confidence=cfg["confidence"], seed=b["seed"])
    coll = ("–" if s["mean_collisions_per_episode"] is None else
            f"{s['mean_collisions_per_episode']:.2f} ± {_num(s['std_collisions_per_episode'], 2)}")
    lines.append([f"mean ± std ({s['seeds']} seed{'s' if s['seeds'] > 1 else ''})", *[_mean_std_pct(s["mean_per_map"][m], s["std_per_map"][m])
                                                       for m in maps],
                  _mean_std_pct(s["mean_pooled"], s["std_pooled"]), coll])
    out += [markdown_table(headers, lines), ""]
    counted = f" over the {s['seeds']} seeds with every map" if missing else ""
    if missing:
        out.append(f"- Missing row files: {', '.join(missing)}; the figures below are{counted}.")
    if s["note"]:
        out.append(f"- {s['note'].capitalize()}.")
    lo, hi = s["iqm_ci"]
    out.append(f"- Interquartile mean of the per-map success rates over seeds × maps (Agarwal et al. 2021): "
               f"{_pct(s['iqm'])} % [{100 * s['confidence']:.0f} % interval {_pct(lo)}, {_pct(hi)}] (stratified "
               f"bootstrap: the seeds resampled within each map, {s['reps']} resamples, seed {s['bootstrap_seed']}, "
               "percentile interval).")
    worst = s["per_seed"][s["worst_seed"]]
    ok = s["worst_pooled"] >= target
    if missing and ok:  # a seed not evaluated could still be below the target
        verdict = f"cannot tell ({len(rows) - s['seeds']} of {len(rows)} seeds not evaluated on every map)"
    else:
        verdict = "met" if ok else "not met"
    out.append(f"- Worst seed, success pooled over maps {', '.join(maps)}: `{s['worst_seed']}` "
               f"{worst['successes']}/{worst['episodes']} = {_pct(s['worst_pooled'])} %, against our target (ours, "
               f"not the paper's) of at least {100 * target:.0f} %: {verdict}.")
    return "\n".join([*out, ""])


def seeds_section(results: dict, cfg: Mapping) -> str:
    """The tables of every entry of ``cfg["seeds"]`` (:func:`seed_table`); "" without any."""
    return "\n".join(seed_table(results, cfg, name, rows) for name, rows in check_seeds_block(cfg).items())


def table1(results: dict, cfg: Mapping) -> str:
    """The full system per map and over all maps."""
    row = cfg["claims"]["full_row"]
    summ = row_summaries(results, row, cfg["maps"])
    lines = [[m, success_cell(summ.get(m)), *metric_cells(summ.get(m))] for m in [*cfg["maps"], ALL_MAPS]]
    return markdown_table(["map", "success [95 % interval]", *METRIC_HEADERS], lines)


def segmentation_block(cfg: Mapping, segmenter: str) -> dict | None:
    """The test-split metrics block (``overall``, ``per_map``) of a perception option, from the file that
    ``cfg["segmentation_metrics"]`` names for it; a fixed value gives every metric that value."""
    src = cfg["segmentation_metrics"].get(segmenter)
    if src is None:
        return None
    if "value" in src:
        v = {k: src["value"] for k in ("iou", "dice", "f1", "pixel_accuracy")}
        return {"overall": v, "per_map": {m: v for m in cfg["maps"]}, "note": src["note"]}
    path = Path(src["file"])
    if not path.is_file():
        return None
    node = json.loads(path.read_text())
    for key in src["key"].split("."):
        node = node[key]
    return node


def segmentation_metric(cfg: Mapping, segmenter: str, metric: str) -> tuple:
    """(pooled value, lowest map, highest map) of a test-split metric, or (None, None, None)."""
    block = segmentation_block(cfg, segmenter) if segmenter else None
    if block is None or metric not in block["overall"]:
        return None, None, None
    per_map = [block["per_map"][m][metric] for m in cfg["maps"] if m in block.get("per_map", {})]
    value = block["overall"][metric]
    return value, min(per_map, default=value), max(per_map, default=value)


def segmentation_table(cfg: Mapping) -> str:
    """Each perception option's test-split IoU, Dice, F1 and pixel accuracy, per map and pooled, beside the
    paper's."""
    metrics = list(cfg["paper"]["segmentation"])
    lines = [["the paper (Mask R-CNN, real video)", "all", *[f"{v:.3f}" for v in cfg["paper"]["segmentation"].values()]]]
    for seg in cfg["segmentation_metrics"]:
        block = segmentation_block(cfg, seg)
        if block is None:
            lines.append([seg, "all", *[MISSING] * len(metrics)])
            continue
        for m in [*cfg["maps"], ALL_MAPS]:
            values = block["overall"] if m == ALL_MAPS else block.get("per_map", {}).get(m)
            lines.append([seg, m, *[_num(values.get(k), 3) if values else MISSING for k in metrics]])
    return markdown_table(["segmenter", "map", *metrics], lines)


def _segmenter_of(results: dict, row: str, maps) -> str | None:
    for m in maps:
        if (row, m) in results:
            return results[(row, m)]["config"]["perception"]["segmenter"]
    return None


def table2(results: dict, cfg: Mapping) -> str:
    """The ablations with the test-split IoU of their perception option."""
    maps = list(cfg["maps"])
    lines = []
    for row in cfg["table2_rows"]:
        summ = row_summaries(results, row, maps)
        seg = _segmenter_of(results, row, maps)
        iou = segmentation_metric(cfg, seg, "iou")[0] if seg else None
        lines.append([cfg["labels"][row], seg or MISSING, _num(iou, 3) if iou is not None else MISSING,
                      *[success_cell(summ.get(m)) for m in maps], success_cell(summ.get(ALL_MAPS)),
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


README_BEGIN = "<!-- results table: written by recipes/report.py from results/REPORT.md; do not edit -->"
README_END = "<!-- end of the results table -->"


def results_table(results: dict, cfg: Mapping) -> str:
    """The README's table: every row of ``cfg["labels"]`` that was evaluated, its successes per map, the pooled
    rate with its interval and the collisions per episode per map."""
    maps = list(cfg["maps"])
    lines = []
    for row, label in cfg["labels"].items():
        summ = row_summaries(results, row, maps)
        if not summ:
            continue
        cells = [f"{summ[m]['successes']}/{summ[m]['episodes']}" if m in summ else MISSING for m in maps]
        pooled = summ.get(ALL_MAPS)
        rate = (f"{100 * pooled['success_rate']:.0f} % [{100 * pooled['success_interval'][0]:.0f}, "
                f"{100 * pooled['success_interval'][1]:.0f}]" if pooled else MISSING)
        coll = " / ".join(f"{summ[m]['collisions_per_episode']:.2f}" if m in summ else MISSING for m in maps)
        lines.append([label, *cells, rate, coll])
    return markdown_table(["row", *maps, "all maps [95 %]", f"collisions / episode ({' / '.join(maps)})"], lines)


def readme_with_results(readme: str, table: str) -> str:
    """``readme`` with the text between ``README_BEGIN`` and ``README_END`` replaced by ``table``; a ValueError
    when the markers are missing."""
    if README_BEGIN not in readme or README_END not in readme:
        raise ValueError(f"the README has no results block: put {README_BEGIN!r} and {README_END!r} around it")
    head, rest = readme.split(README_BEGIN, 1)
    _, tail = rest.split(README_END, 1)
    return f"{head}{README_BEGIN}\n{table}\n{README_END}{tail}"


def failure_markdown(lines: list[dict]) -> str:
    """The failure-class table of ``failure_line`` dicts: one line per row and map."""
    out = ["| row | map | success | collisions/ep | failures | contacts (shown 1.5 m before) |",
           "|---|---|---|---|---|---|"]
    for d in lines:
        fails = ", ".join(f"{n} {k}" for k, n in d["failures"].items()) or "none"
        kinds = ", ".join(f"{n} {k}" for k, n in d["contact_kinds"].items()) or "none"
        shown = "" if d["contacts"] == 0 else f" ({d['contacts_shown_rate']:.0%})"
        out.append(f"| {d['row']} | {d['map']} | {d['successes']}/{d['episodes']} | {d['collisions_per_episode']:.2f} | "
                   f"{fails} | {kinds}{shown} |")
    return "\n".join(out)


def failure_classes(results: dict, cfg: Mapping) -> str:
    """The failure-class table of every row file, in the order of ``cfg["labels"]`` and ``cfg["maps"]``; files
    without contact records (older code) are named below it."""
    lines, old = [], []
    for row in cfg["labels"]:
        for m in cfg["maps"]:
            if (row, m) in results:
                try:
                    lines.append({**failure_line(results[(row, m)], name=f"{row}_{m}.json"),
                                  "row": cfg["labels"][row]})
                except ValueError:
                    old.append(f"{row}_{m}")
    table = failure_markdown(lines)
    return table + (f"\n\nWithout contact records (older code): {', '.join(old)}." if old else "")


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


def _methods_section(results: dict, cfg: Mapping) -> list[str]:
    """One paragraph per method of the paper's Tables 3-4 (``cfg["methods"]``): its reference, what the original
    is, the row standing in for it (that row's own description when it was evaluated) and how ours differs, and
    its measured success per map."""
    lines = ["## The paper's methods and our stand-ins", ""]
    maps = list(cfg["maps"])
    for ref, m in cfg["methods"].items():
        row = m["row"]
        name = "Ours" if ref == "ours" else f"[{ref}]"
        docs = [results[(row, mp)] for mp in maps if (row, mp) in results]
        summ = row_summaries(results, row, maps)
        measured = (", ".join(f"map {mp} {success_cell(summ.get(mp))}" for mp in maps) if docs
                    else f"{MISSING} (not evaluated)")
        parts = [f"**{name}** {m['original']}.",
                 f"Our row `{row}` ({cfg['labels'][row]})" + (f": {docs[0]['doc']}." if docs else ".")]
        if m.get("differs"):
            parts.append(f"How it differs: {m['differs']}.")
        parts.append(f"Success: {measured}.")
        lines += [" ".join(parts), ""]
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


def _figures_section(figures: dict, report_path: Path) -> list[str]:
    """Figs. 4-6 as ``tr_forest.reporting.figures`` drew them, linked relative to ``report_path``."""
    md = ["## Figures", ""]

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
    return md


def claims_markdown(lines: list[dict]) -> str:
    """The claim lines, one table per section of the paper."""
    out = []
    for section in dict.fromkeys(line["section"] for line in lines):
        out += [f"### {section}", "", markdown_table(
            ["claim", "the paper", "ours [95 % interval]", "verdict", "where our setup differs"],
            [[x["claim"], x["paper"], x["ours"], x["text"], x["differs"] or "–"]
             for x in lines if x["section"] == section]), ""]
    return "\n".join(out)


def full_system_training(results: dict, cfg: Mapping) -> tuple[int | None, int | None]:
    """(convergence point, frames trained) of the full system's run: the ``history.json`` beside its checkpoint;
    (None, None) without one."""
    full = cfg["claims"]["full_row"]
    docs = [doc for (row, _), doc in sorted(results.items()) if row == full and doc.get("checkpoint")]
    if not docs:
        return None, None
    history = Path(docs[0]["checkpoint"]).parent / "history.json"
    if not history.is_file():
        return None, None
    h = json.loads(history.read_text())
    frames = h.get("frames_total", (h.get("frames") or [None])[-1])
    return h.get("converged_at_frames"), frames


def build_report(results: dict, cfg: Mapping, report_path: Path, command: str, figures: dict | None = None,
                 reward: Mapping | None = None) -> dict:
    """The markdown of REPORT.md (``"markdown"``), each table on its own (``"table1"`` ... ``"claims"``,
    ``"failures"``, ``"results"``: the README's table) and the claim lines (``"verdicts"``). ``figures``: what
    ``tr_forest.reporting.figures`` drew (``trajectories``, ``training_curves``, ``segmentation``), linked
    relative to ``report_path``; ``reward``: train_sac.yaml's reward block (the paper's reward check). With entries
    in ``cfg["seeds"]``, a "Training seeds" section (``"seeds"``: :func:`seeds_section`). A ValueError when the row
    files come from several code revisions and ``cfg["require_one_commit"]``, or for a bad ``seeds`` block."""
    figures = figures or {}
    commit = check_one_commit(results, cfg["require_one_commit"])
    converged, trained = full_system_training(results, cfg)
    verdicts = P.all_claims(results, cfg, lambda seg, metric: segmentation_metric(cfg, seg, metric), converged,
                            trained)
    claims_md = claims_markdown(verdicts)
    tables = {"table1": table1(results, cfg), "table2": table2(results, cfg), "table3": table3(results, cfg),
              "table4": table4(results, cfg), "claims": claims_md, "failures": failure_classes(results, cfg),
              "segmentation": segmentation_table(cfg), "results": results_table(results, cfg),
              "seeds": seeds_section(results, cfg)}
    full_label = cfg["labels"][cfg["claims"]["full_row"]]
    v_refs = sorted({doc["summary"].get("v_ref_mps") for doc in results.values()} - {None})
    counts = {v: sum(x["verdict"] == v for x in verdicts) for v in (P.AGREE, P.DISAGREE, P.CANNOT_TELL)}
    code = (f"Every row ran on code `{commit}`." if commit else
            "The rows ran on several code revisions (listed under \"How the numbers were made\"): a draft.")
    md = ["# Evaluation report", "",
          (f"Written by `{command}` from {len(results)} row files of `recipes/evaluate.py`. {code} Success: the "
          "goal reached with zero collisions. Rates come with their Wilson 95 % interval; other metrics are mean "
          "± std over episodes (time to goal over successful episodes only; lateral deviation to the true route "
          "centerline, its mean pooled over all steps). SPL = S · ℓ / max(ℓ, p) (ℓ the true route from start to "
          "goal, p the path driven); time score = S · (ℓ / v_ref) / clip(t, 2ℓ / v_ref, 8ℓ / v_ref) with v_ref "
          f"= {', '.join(f'{v:g}' for v in v_refs) or '–'} m/s. Rows or maps not evaluated are marked "
          f"{MISSING}."), "",
          "## The paper's claims", "",
          ("Each line: the paper's number, ours with its 95 % interval (Wilson for rates, Student t for means, "
           "the spread over our three maps for segmentation figures), and a verdict: agree (the paper's value "
           "lies in our interval, or the ordering it claims holds outside the intervals), disagree (outside, or "
           "the opposite ordering), cannot tell (the intervals overlap, or a row is missing). Rows standing in "
           "for the paper's comparison methods are ours, not the originals; the last column says how each "
           f"differs. {counts[P.AGREE]} agree, {counts[P.DISAGREE]} disagree, {counts[P.CANNOT_TELL]} cannot "
           "tell."), "", claims_md,
          "## Where the paper contradicts itself", "",
          *(f"- {line}" for line in P.paper_inconsistencies(cfg, reward or {"w_trail": 1.0, "w_deviation": 0.0,
                                                                             "d_max_m": 1.0})), "",
          "## Our targets (ours, not the paper's)", "",
          (f"For {full_label}: success ≥ {100 * cfg['targets']['success']:.0f} %, collisions ≤ "
          f"{cfg['targets']['collisions_per_episode']} per episode, lateral deviation ≤ "
          f"{cfg['targets']['lateral_deviation_m']} m, on each map:"), "",
          markdown_table(["map", "success", "collisions / episode", "lateral deviation"],
                         target_checks(results, cfg)),
          "", *(f"- {line}" for line in target_beats(results, cfg)),
          "", "## Results at a glance", "", README_BEGIN, tables["results"], README_END,
          "", f"## Table 1: {full_label} per map", "", tables["table1"], "",
          *(["## Training seeds", "",
             ("Each seed row is one training seed's policy evaluated on the same worlds, reported on its own and "
              "across the seeds, as Henderson et al. 2018 and Agarwal et al. 2021 ask of RL results: the mean ± "
              "sample std across seeds, and the interquartile mean of the seeds' per-map success rates with a "
              "stratified bootstrap interval."), "", tables["seeds"]] if tables["seeds"] else []),
          "## Table 2: ablations", "", tables["table2"], "",
          "## Segmentation (test split)", "", tables["segmentation"], "",
          "## Table 3: comparisons, success per map", "", tables["table3"], "",
          "## Table 4: comparisons, aggregate metrics over all maps", "", tables["table4"], "",
          "## How the episodes that failed ended", "", tables["failures"], ""]
    md += _figures_section(figures, report_path)
    md += _methods_section(results, cfg)
    md += _rows_section(results, cfg)
    md += _reproduction(results, cfg)
    return {**tables, "markdown": "\n".join(md) + "\n", "verdicts": verdicts, "commit": commit}
