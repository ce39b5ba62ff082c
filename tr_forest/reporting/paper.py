"""The paper's numbers beside ours: one claim line each, with our interval and a verdict, and the paper's own
inconsistencies. Reads the row files of ``recipes/evaluate.py`` and the ``report.paper`` / ``report.methods``
blocks of ``configs/report.yaml`` (the paper's Tables 1-4, its segmentation figures and its convergence point).

Every line is a dict: ``section``, ``claim``, ``paper``, ``ours`` (with its 95 % interval), ``verdict`` (agree /
disagree / cannot tell) and ``differs`` (where our setup differs in a way that bears on the verdict). How a verdict
is reached:

| what | interval | agree | disagree |
|---|---|---|---|
| a success rate p | Wilson, over the episodes | p inside our interval | p outside (ours higher / lower) |
| a mean (time, lateral deviation, collisions, reward) | Student t, over the episodes | the paper's value inside | outside |
| "A beats B" on success | both Wilson intervals | A's lies above B's | A's lies below B's |
| "A beats B" on a mean (lower is better) | both t intervals | A's lies below B's | A's lies above B's |
| a segmentation figure | the spread over our three maps | the paper's value inside | outside |
| the convergence point | ``convergence_tolerance_steps`` either side of ours | the paper's inside | outside |

Anything missing (a row, a map, a training history) gives "cannot tell" with what is missing named.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from scipy import stats

from tr_forest.evaluation.files import ALL_MAPS
from tr_forest.evaluation.nav_metrics import wilson_interval

AGREE, DISAGREE, CANNOT_TELL = "agree", "disagree", "cannot tell"
MISSING = "missing"

# metric: (what it is called, unit, per-episode value of an episode dict, digits, lower is better)
METRICS = {
    "success": ("success", "%", None, 1, False),
    "time_to_goal_s": ("time to goal", "s", lambda e: e["duration_s"] if e["success"] else None, 1, True),
    "lateral_deviation_m": ("lateral deviation", "m", lambda e: e["mean_abs_lateral_m"], 2, True),
    "collisions_per_episode": ("collisions / episode", "", lambda e: e["collisions"], 2, True),
    "reward_per_episode": ("reward / episode", "", lambda e: e["reward"], 1, False),
}
TABLE4_METRICS = ("success", "time_to_goal_s", "lateral_deviation_m", "collisions_per_episode")
SEGMENTATION_NAMES = {"iou": "IoU", "dice": "Dice (DSC)", "f1": "F1", "pixel_accuracy": "pixel accuracy"}


def _where(map_name: str) -> str:
    return "all maps" if map_name == ALL_MAPS else f"map {map_name}"


# ------------------------------------------------------------------------------------------------- estimates
class Estimate:
    """One metric of one row over some maps: the value and its interval at ``confidence``, from the episodes."""

    def __init__(self, metric: str, episodes: list[dict], confidence: float = 0.95):
        self.metric, self.n = metric, len(episodes)
        if metric == "success":
            k = sum(bool(e["success"]) for e in episodes)
            self.value = k / self.n
            self.low, self.high = wilson_interval(k, self.n, confidence)
            self.text = f"{k}/{self.n} = {100 * self.value:.1f} % [{100 * self.low:.1f}, {100 * self.high:.1f}]"
            return
        values = np.array([v for v in map(METRICS[metric][2], episodes) if v is not None], dtype=np.float64)
        self.n = len(values)
        if self.n == 0:
            self.value = self.low = self.high = math.nan
            self.text = "no successful episode" if metric == "time_to_goal_s" else MISSING
            return
        self.value = float(values.mean())
        half = (float(stats.t.ppf(0.5 + confidence / 2, self.n - 1) * values.std(ddof=1) / math.sqrt(self.n))
                if self.n > 1 else math.inf)
        # every metric here is >= 0 (time, distance, counts): the interval is cut at 0, not extended below it
        self.low, self.high = max(self.value - half, 0.0), self.value + half
        d = METRICS[metric][3]
        self.text = f"{self.value:.{d}f} [{self.low:.{d}f}, {self.high:.{d}f}]"

    @property
    def known(self) -> bool:
        return self.n > 0 and not math.isnan(self.value)


def episodes_of(results: dict, row: str, maps) -> list[dict] | None:
    """The episodes of ``row`` on every map of ``maps`` together; None when one of them was not evaluated."""
    if not all((row, m) in results for m in maps):
        return None
    return [e for m in maps for e in results[(row, m)]["episodes"]]


def estimate(results: dict, row: str, map_name: str, metric: str, maps, confidence: float) -> Estimate | None:
    episodes = episodes_of(results, row, list(maps) if map_name == ALL_MAPS else [map_name])
    return None if episodes is None else Estimate(metric, episodes, confidence)


def paper_value_text(metric: str, value: float) -> str:
    if metric == "success":
        return f"{100 * value:.1f} %"
    return f"{value:g}{(' ' + METRICS[metric][1]) if METRICS[metric][1] else ''}"


def matches(est: Estimate | None, paper: float) -> tuple[str, str]:
    """(verdict, reason) of "the value is ``paper``" against our estimate."""
    if est is None or not est.known:
        return CANNOT_TELL, "not evaluated" if est is None else est.text
    if est.low <= paper <= est.high:
        return AGREE, "the paper's value lies in our interval"
    return DISAGREE, f"ours is {'higher' if est.value > paper else 'lower'}"


def better(a: Estimate | None, b: Estimate | None) -> str:
    """"a beats b": agree when a's interval lies on the better side of b's, disagree when on the worse side."""
    if a is None or b is None or not a.known or not b.known:
        return CANNOT_TELL
    lower_is_better = METRICS[a.metric][4]
    a_lo, a_hi, b_lo, b_hi = a.low, a.high, b.low, b.high
    if lower_is_better:
        a_lo, a_hi, b_lo, b_hi = -a_hi, -a_lo, -b_hi, -b_lo
    if a_lo > b_hi:
        return AGREE
    if a_hi < b_lo:
        return DISAGREE
    return CANNOT_TELL


def all_better(verdicts: list[str]) -> str:
    """"beats every one": disagree if any one beats it, agree if it beats all, else cannot tell."""
    if DISAGREE in verdicts:
        return DISAGREE
    return AGREE if verdicts and all(v == AGREE for v in verdicts) else CANNOT_TELL


# ------------------------------------------------------------------------------------------------- the claims
def _line(section, claim, paper, ours, verdict, reason="", differs="") -> dict:
    text = verdict if not reason or verdict == AGREE else f"{verdict} ({reason})"
    return {"section": section, "claim": claim, "paper": paper, "ours": ours, "verdict": verdict, "text": text,
            "differs": differs}


def _label(cfg: Mapping, row: str) -> str:
    return cfg["labels"].get(row, row)


def _method_row(cfg: Mapping, ref: str) -> str:
    return cfg["methods"][ref]["row"]


def _method_name(cfg: Mapping, ref: str) -> str:
    return "ours (full system)" if ref == "ours" else f"[{ref}]"


def _stand_in(cfg: Mapping, ref: str) -> str:
    m = cfg["methods"][ref]
    return "" if ref == "ours" else f"a stand-in, not the original method: {m['differs']}"


def table1_claims(results: dict, cfg: Mapping) -> list[dict]:
    """The paper's Table 1: the full system per map and over all maps, every metric."""
    full, conf, maps = cfg["claims"]["full_row"], cfg["confidence"], cfg["maps"]
    notes = cfg["setup_differs"]
    out = []
    for m, paper in cfg["paper"]["table1"].items():
        for metric, value in paper.items():
            est = estimate(results, full, m, metric, maps, conf)
            verdict, reason = matches(est, value)
            out.append(_line("Table 1", f"{_label(cfg, full)}, {_where(m)}: {METRICS[metric][0]}",
                             paper_value_text(metric, value), est.text if est else MISSING, verdict, reason,
                             notes.get(metric, "")))
    return out


def table2_claims(results: dict, cfg: Mapping, segmentation_iou) -> list[dict]:
    """The paper's Table 2: each ablation's success and collisions over all maps and its segmenter's IoU, then
    "the full system beats each ablation" and "... every ablation"."""
    conf, maps, full = cfg["confidence"], cfg["maps"], cfg["claims"]["full_row"]
    out, beat = [], []
    full_success = estimate(results, full, ALL_MAPS, "success", maps, conf)
    for row, paper in cfg["paper"]["table2"].items():
        ests = {metric: estimate(results, row, ALL_MAPS, metric, maps, conf)
                for metric in ("success", "collisions_per_episode")}
        for metric, est in ests.items():
            verdict, reason = matches(est, paper[metric])
            out.append(_line("Table 2", f"{_label(cfg, row)}: {METRICS[metric][0]}, all maps",
                             paper_value_text(metric, paper[metric]), est.text if est else MISSING, verdict,
                             reason, cfg["setup_differs"].get(metric, "")))
        seg = cfg["table2_segmenters"].get(row)
        value, low, high = segmentation_iou(seg)
        verdict, reason = _range_verdict(value, low, high, paper["iou"])
        out.append(_line("Table 2", f"{_label(cfg, row)}: trail IoU ({seg})", f"{paper['iou']:.2f}",
                         _range_text(value, low, high), verdict, reason, cfg["setup_differs"]["segmentation"]))
        if row != full:
            other = ests["success"]
            v = better(full_success, other)
            beat.append(v)
            out.append(_line("Table 2", f"{_label(cfg, full)} beats {_label(cfg, row)} (success, all maps)",
                             f"{100 * cfg['paper']['table2'][full]['success']:.1f} % vs {100 * paper['success']:.1f} %",
                             f"{full_success.text if full_success else MISSING} vs {other.text if other else MISSING}",
                             v, "" if v != CANNOT_TELL else "intervals overlap or a row is missing"))
    v = all_better(beat)
    out.append(_line("Table 2", f"{_label(cfg, full)} beats every ablation", "yes",
                     ", ".join(beat) or MISSING, v))
    return out


def _range_text(value, low, high) -> str:
    if value is None:
        return MISSING
    return f"{value:.3f} [{low:.3f}, {high:.3f}]"


def _range_verdict(value, low, high, paper: float) -> tuple[str, str]:
    if value is None:
        return CANNOT_TELL, "not measured"
    if low <= paper <= high:
        return AGREE, ""
    return DISAGREE, f"ours is {'higher' if value > paper else 'lower'}"


def segmentation_claims(cfg: Mapping, segmentation_metrics) -> list[dict]:
    """The paper's segmentation figures (IoU, DSC, F1, pixel accuracy of Mask R-CNN) against ours, pooled over
    the test split, with the spread over the three maps as the interval."""
    out = []
    seg = cfg["paper_segmenter"]
    for metric, paper in cfg["paper"]["segmentation"].items():
        value, low, high = segmentation_metrics(seg, metric)
        verdict, reason = _range_verdict(value, low, high, paper)
        out.append(_line("Segmentation", f"Mask R-CNN ({seg}): {SEGMENTATION_NAMES.get(metric, metric)}", f"{paper:g}",
                         _range_text(value, low, high), verdict, reason, cfg["setup_differs"]["segmentation"]))
    return out


def table3_claims(results: dict, cfg: Mapping) -> list[dict]:
    """The paper's Table 3: each method's success per map against its stand-in's, then who is best per map."""
    conf, maps = cfg["confidence"], cfg["maps"]
    out = []
    for ref, per_map in cfg["paper"]["table3"].items():
        row = _method_row(cfg, ref)
        for m, value in per_map.items():
            est = estimate(results, row, m, "success", maps, conf)
            verdict, reason = matches(est, value)
            out.append(_line("Table 3", f"{_method_name(cfg, ref)} ({_label(cfg, row)}), map {m}: success",
                             paper_value_text("success", value), est.text if est else MISSING, verdict, reason,
                             _stand_in(cfg, ref)))
    for m, winner in cfg["paper"]["table3_best"].items():
        out.append(_best_line("Table 3", results, cfg, winner, m, "success"))
    return out


def _best_line(section: str, results: dict, cfg: Mapping, winner_ref: str, m: str, metric: str) -> dict:
    conf, maps = cfg["confidence"], cfg["maps"]
    winner = _method_row(cfg, winner_ref)
    w = estimate(results, winner, m, metric, maps, conf)
    others = [ref for ref in cfg["paper"]["table3"] if ref != winner_ref]
    verdicts = [better(w, estimate(results, _method_row(cfg, ref), m, metric, maps, conf)) for ref in others]
    v = all_better(verdicts)
    where = _where(m)
    beaten_by = [_method_name(cfg, ref) for ref, x in zip(others, verdicts) if x == DISAGREE]
    reason = (f"beaten by {', '.join(beaten_by)}" if beaten_by else
              "intervals overlap or a row is missing" if v == CANNOT_TELL else "")
    return _line(section, f"{_method_name(cfg, winner_ref)} is best on {METRICS[metric][0]}, {where}", "yes",
                 f"{w.text if w else MISSING}; against the others: {', '.join(verdicts)}", v, reason,
                 "the others are stand-ins" if winner_ref == "ours" else _stand_in(cfg, winner_ref))


def table4_claims(results: dict, cfg: Mapping) -> list[dict]:
    """The paper's Table 4: each method's four metrics over all maps, then "ours is best on all four"."""
    conf, maps = cfg["confidence"], cfg["maps"]
    out = []
    for ref, paper in cfg["paper"]["table4"].items():
        row = _method_row(cfg, ref)
        for metric in TABLE4_METRICS:
            est = estimate(results, row, ALL_MAPS, metric, maps, conf)
            verdict, reason = matches(est, paper[metric])
            differs = "; ".join(x for x in (_stand_in(cfg, ref), cfg["setup_differs"].get(metric, "")) if x)
            out.append(_line("Table 4", f"{_method_name(cfg, ref)} ({_label(cfg, row)}): {METRICS[metric][0]}, "
                             "all maps", paper_value_text(metric, paper[metric]), est.text if est else MISSING,
                             verdict, reason, differs))
    best = [_best_line("Table 4", results, cfg, "ours", ALL_MAPS, metric) for metric in TABLE4_METRICS]
    v = all_better([b["verdict"] for b in best])
    out += best
    out.append(_line("Table 4", "ours (full system) is best on all four metrics", "yes",
                     ", ".join(f"{METRICS[m][0]}: {b['verdict']}" for m, b in zip(TABLE4_METRICS, best)), v))
    return out


def modality_claims(results: dict, cfg: Mapping) -> list[dict]:
    """The paper's reading of Table 3: LiDAR methods excel on the rugged map, vision wins where trails fork."""
    conf, maps = cfg["confidence"], cfg["maps"]
    out = []
    for c in cfg["paper"]["modality"]:
        a_row, b_row = _method_row(cfg, c["winner"]), _method_row(cfg, c["loser"])
        a = estimate(results, a_row, c["map"], "success", maps, conf)
        b = estimate(results, b_row, c["map"], "success", maps, conf)
        v = better(a, b)
        paper = cfg["paper"]["table3"]
        out.append(_line("Modalities", f"map {c['map']}: {_method_name(cfg, c['winner'])} beats "
                         f"{_method_name(cfg, c['loser'])} ({c['why']})",
                         f"{100 * paper[c['winner']][c['map']]:.1f} % vs {100 * paper[c['loser']][c['map']]:.1f} %",
                         f"{a.text if a else MISSING} vs {b.text if b else MISSING}", v,
                         "" if v != CANNOT_TELL else "intervals overlap or a row is missing",
                         "; ".join(x for x in (_stand_in(cfg, c["winner"]), _stand_in(cfg, c["loser"])) if x)))
    return out


def convergence_claim(cfg: Mapping, converged_at: int | None, trained_frames: int | None) -> list[dict]:
    """"The reward plateaus after about 120k steps" against the full system's own training history."""
    paper = cfg["paper"]["convergence_steps"]
    tol = cfg["convergence_tolerance_steps"]
    differs = (f"trained {trained_frames} SAC decisions (the paper: about {cfg['paper']['training_steps']})"
               if trained_frames is not None else "no training history")
    if converged_at is None:
        return [_line("Training", "the reward plateaus (converges) after about 120,000 steps", f"{paper}",
                      "not converged" if trained_frames is not None else MISSING, CANNOT_TELL,
                      "no convergence point in the training history", differs)]
    v = AGREE if abs(converged_at - paper) <= tol else DISAGREE
    reason = "" if v == AGREE else f"ours {'later' if converged_at > paper else 'earlier'}"
    return [_line("Training", "the reward plateaus (converges) after about 120,000 steps", f"{paper}",
                  f"{converged_at} [{converged_at - tol}, {converged_at + tol}]", v, reason, differs)]


def all_claims(results: dict, cfg: Mapping, segmentation_metrics, converged_at=None, trained_frames=None) -> list:
    """Every claim line, in the report's order. ``segmentation_metrics(segmenter, metric)`` -> (pooled value,
    lowest map, highest map) or (None, None, None)."""
    def iou(seg):
        return segmentation_metrics(seg, "iou") if seg else (None, None, None)

    return [*table1_claims(results, cfg), *table2_claims(results, cfg, iou), *segmentation_claims(
        cfg, segmentation_metrics), *table3_claims(results, cfg), *table4_claims(results, cfg),
        *modality_claims(results, cfg), *convergence_claim(cfg, converged_at, trained_frames)]


# ------------------------------------------------------------------------------------------------- the paper
def possible_rate(rate: float, n: int, decimals: int = 1) -> bool:
    """Whether a rate printed as ``rate`` (a fraction, rounded to ``decimals`` in percent) can come from n
    episodes: some k/n rounds to it."""
    return any(abs(round(100 * k / n, decimals) - round(100 * rate, decimals)) < 1e-9 for k in range(n + 1))


def paper_inconsistencies(cfg: Mapping, reward: Mapping) -> list[str]:
    """One line for each place where the paper's numbers cannot all be true, computed from ``cfg["paper"]`` and
    our ``reward`` block (its weights)."""
    p = cfg["paper"]
    per_map, pooled = p["episodes_per_map"], p["episodes_per_map"] * len(cfg["maps"])
    bad = []
    for m, metrics in p["table1"].items():
        n = pooled if m == ALL_MAPS else per_map
        if not possible_rate(metrics["success"], n):
            bad.append(f"Table 1 map {m} {100 * metrics['success']:.1f} % of {n}")
    for row, metrics in p["table2"].items():
        if not possible_rate(metrics["success"], pooled):
            bad.append(f"Table 2 {row} {100 * metrics['success']:.1f} % of {pooled}")
    for ref, maps in p["table3"].items():
        for m, rate in maps.items():
            if not possible_rate(rate, per_map):
                bad.append(f"Table 3 [{ref}] map {m} {100 * rate:.1f} % of {per_map}")
    lines = []
    if bad:
        lines.append(f"Success rates that no whole number of episodes gives ({per_map} per map, {pooled} pooled): "
                     + "; ".join(bad) + ".")
    seg = p["segmentation"]
    dice_of_iou = 2 * seg["iou"] / (1 + seg["iou"])
    lines.append(f"An IoU of {seg['iou']} implies a Dice coefficient of {dice_of_iou:.3f} (Dice = 2 IoU / (1 + "
                 f"IoU) for the same masks), but the paper gives DSC {seg['dice']}; and on binary masks F1 and Dice "
                 f"are one measure, yet it gives F1 {seg['f1']} beside DSC {seg['dice']}.")
    t1 = p["table1"][ALL_MAPS]
    steps = t1["time_to_goal_s"] * p["sac_rate_hz"]
    floor = reward["w_trail"] - reward["w_deviation"] * (t1["lateral_deviation_m"] / reward["d_max_m"]) ** 2
    lines.append(f"A reward of +{t1['reward_per_episode']} per episode against an on-trail term of +w1 per step: "
                 f"a {t1['time_to_goal_s']} s episode at the paper's {p['sac_rate_hz']} Hz SAC rate has "
                 f"{steps:.0f} steps, and with w1 = {reward['w_trail']} (the paper gives no weights; ours) an "
                 f"on-trail robot at its own mean deviation of {t1['lateral_deviation_m']} m collects at least "
                 f"{floor:.2f} per step before collisions, {floor * steps:.0f} per episode.")
    return lines
