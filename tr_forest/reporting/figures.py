"""The figures of the report (``tr_forest.reporting.report``): every row's path on one world per map (the paper's Fig. 5),
the training curves of the rows' checkpoints (Fig. 6) and the segmentation of one frame per map by each
perception option (Fig. 4); and, for one episode of a SAC row, its residual against Pure Pursuit's command
(``residual_figure``, ``recipes/residual_figures.py``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tr_forest import validation as V
from tr_forest.envs.forest_env import STATUS_NAMES
from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import get_map_spec
from tr_forest.io import save_figure
from tr_forest.reporting.viz import draw_map, mask_overlay


def _world_of(doc: dict, map_seed: int):
    overrides = doc["config"]["env"].get("map_overrides") or {}
    return generate_world(get_map_spec(doc["map"]).with_overrides(**overrides), map_seed)


def trajectory_figures(results: dict, rows: list[str], maps: list[str], labels: dict, fig_dir: Path) -> list:
    """Per map, the paths of every row of ``rows`` evaluated there, on the world of its first episode (every
    row drove the same worlds). Returns ``[(map, path, world seed, rows drawn)]``."""
    out = []
    for m in maps:
        docs = [(row, results[(row, m)]) for row in rows if (row, m) in results]
        if not docs:
            continue
        seed = docs[0][1]["episodes"][0]["map_seed"]
        fig, ax = plt.subplots(figsize=(8, 8))
        draw_map(ax, _world_of(docs[0][1], seed))
        drawn = []
        for k, (row, doc) in enumerate(docs):
            ep = next((e for e in doc["episodes"] if e["map_seed"] == seed and e.get("trajectory_xy")), None)
            if ep is None:
                continue
            xy = np.asarray(ep["trajectory_xy"])
            ax.plot(xy[:, 0], xy[:, 1], "-", lw=1.6, color=plt.cm.tab10(k % 10), zorder=6,
                    label=f"{labels.get(row, row)}: {ep['status']}, {ep['collisions']} coll.")
            drawn.append(row)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
        ax.set_title(f"Map {m}, world {seed}: every row from the same start")
        path = fig_dir / f"trajectories_map{m}.png"
        save_figure(fig, path, dpi=90, bbox_inches="tight")
        plt.close(fig)
        out.append((m, path, seed, drawn))
    return out


def training_curves(results: dict, rows: list[str], fig_dir: Path, report_dir: Path, curve_cfg: dict) -> list:
    """Per checkpoint directory of ``rows``: its ``training_curve.png`` (linked), or one plotted from its
    ``history.json``; and the convergence frame and frames to 90 % success the run recorded. Returns ``[(rows,
    image or None, converged at frames or None, directory, frames to 90 % success by map or None)]``."""
    from tr_forest.training.curves import plot_training_curve

    by_dir: dict[Path, list[str]] = {}
    for row in rows:
        ckpt = next((d["checkpoint"] for (r, _), d in sorted(results.items())
                     if r == row and d["checkpoint"]), None)
        if ckpt:
            by_dir.setdefault(Path(ckpt).parent, []).append(row)
    out = []
    for run_dir, run_rows in by_dir.items():
        history_file = run_dir / "history.json"
        history = json.loads(history_file.read_text()) if history_file.is_file() else None
        image = run_dir / "training_curve.png"
        if not image.is_file():
            image = None
            if history and history.get("frames"):
                image = fig_dir / f"training_{run_rows[0]}.png"
                plot_training_curve(history["frames"], history["episode_reward"], str(image), **curve_cfg,
                                    title=f"{', '.join(run_rows)}: {run_dir.name}")
        rel = None if image is None else Path(os.path.relpath(image, report_dir))
        history = history or {}
        out.append((run_rows, rel, history.get("converged_at_frames"), run_dir,
                    frames_to_90(history, run_dir, curve_cfg.get("ma_window", 20))))
    return out


def frames_to_90(history: dict, run_dir: Path, window: int) -> dict | None:
    """Frames to a 90 % trailing success rate per map, as the run recorded it, else computed from its per-episode
    history (runs from before ``frames_to_90pct_success`` was recorded) with the maps of its ``config.yaml``;
    None without either."""
    from omegaconf import OmegaConf

    from tr_forest.envs.forest_env import map_families
    from tr_forest.training.curves import frames_to_success_rate

    if history.get("frames_to_90pct_success") is not None:
        return history["frames_to_90pct_success"]
    config = run_dir / "config.yaml"
    if not history.get("success") or not config.is_file():
        return None
    env_map = OmegaConf.load(config).env.map
    names = [str(m) for m in map_families(env_map if isinstance(env_map, str) else OmegaConf.to_container(env_map))]
    index = history.get("map_index")
    return frames_to_success_rate(history["frames"], history["success"],
                                  index if index and len(index) == len(history["success"]) else None,
                                  target=0.9, window=window, map_names=names)


def segmentation_examples(perception: dict, segmenters: list[str], maps: list[str], world_seed: int,
                          path: Path) -> dict:
    """One camera frame per map (the start of world ``world_seed``), its true trail mask and each segmenter's
    mask, in one figure. Returns the per-frame IoU of each segmenter by map."""
    import torch

    from tr_forest.envs import ForestTrailEnv
    from tr_forest.segmenters.metrics import iou
    from tr_forest.training.factories import make_segmenter

    built = {name: make_segmenter({**perception, "segmenter": name}) for name in segmenters}
    fig, axes = plt.subplots(len(maps), 2 + len(built), figsize=(3.2 * (2 + len(built)), 2.6 * len(maps)),
                             squeeze=False)
    ious = {}
    for i, m in enumerate(maps):
        env = ForestTrailEnv(map=m, map_seeds=[world_seed], start_noise=False)
        env.set_seed(world_seed)
        td = env.reset()
        env.close()
        rgb, gt = td["pixels"].numpy(), td["trail_mask_gt"].numpy()
        panels = [("camera", rgb), ("true mask", mask_overlay(rgb, gt))]
        ious[m] = {}
        for name, seg in built.items():
            mask, _ = seg(td[seg.input_key].unsqueeze(0))
            mask = mask[0]
            ious[m][name] = float(iou(mask, torch.from_numpy(gt)))
            panels.append((f"{name} (IoU {ious[m][name]:.2f})", mask_overlay(rgb, mask.numpy())))
        for ax, (title, img) in zip(axes[i], panels):
            ax.imshow(img)
            ax.set_title(f"map {m}: {title}", fontsize=9)
            ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)
    return ious


RESIDUAL_KEYS = ("pp_action", "sac_action", "action", "blend_lambda")  # what residual_figure reads of a rollout


def _rollout_arrays(rollout) -> dict:
    missing = [k for k in RESIDUAL_KEYS if k not in rollout]
    if missing:
        raise ValueError(f"rollout must hold {list(RESIDUAL_KEYS)} (a SAC row's episode, docs/KEYS.md), "
                         f"it lacks {missing}")
    arrays = {k: rollout[k].detach().reshape(rollout.shape[-1], -1).double().numpy() for k in RESIDUAL_KEYS}
    if any(arrays[k].shape[1] != 2 for k in RESIDUAL_KEYS[:3]) or len(arrays["action"]) == 0:
        raise ValueError(f"rollout's pp_action, sac_action and action must be (T, 2) (v, omega) with T >= 1, got "
                         f"{[tuple(arrays[k].shape) for k in RESIDUAL_KEYS[:3]]}")
    return arrays


def _check_row_time(rollout, decision_period: int) -> None:
    """A rollout with ``step_count`` (control ticks before each row) must advance ``decision_period`` ticks a row."""
    if "step_count" not in rollout:
        return
    counts = rollout["step_count"].reshape(-1).numpy()
    expected = np.arange(len(counts)) * decision_period + counts[0]
    if not np.array_equal(counts, expected):
        raise ValueError(f"decision_period must be the rollout's control ticks per row: {decision_period} given, "
                         f"but its step_count runs {counts[:4].tolist()}...")


def _residual_means(a: dict, rows: np.ndarray) -> dict | None:
    if not rows.any():
        return None
    residual, executed = a["sac_action"][rows] - a["pp_action"][rows], a["action"][rows] - a["pp_action"][rows]
    return {"rows": int(rows.sum()),
            "mean_abs_dv_mps": float(np.abs(residual[:, 0]).mean()),
            "mean_abs_domega_radps": float(np.abs(residual[:, 1]).mean()),
            "mean_blend_lambda": float(a["blend_lambda"][rows].mean()),
            "mean_abs_executed_dv_mps": float(np.abs(executed[:, 0]).mean()),
            "mean_abs_executed_domega_radps": float(np.abs(executed[:, 1]).mean())}


def residual_summary(rollout, control_hz: float, decision_period: int, contacts=(), window_s: float = 2.0) -> dict:
    """Numbers of SAC's residual against Pure Pursuit in one episode's rollout (a row per SAC decision; the values
    of its first tick, which the policy chain wrote: ``tr_forest.modules.ControlLoop`` recomputes Pure Pursuit on
    the ticks after it). Row k is the decision at ``k * decision_period / control_hz`` s; a contact (a dict with the
    control tick ``step`` of its onset, counted from 1, as ``EpisodeRecord.contacts``) at ``step / control_hz``
    s. ``episode``: over every row; ``before_first_contact``: over the rows decided in the ``window_s`` seconds
    before the first contact (the decision the contact came in included), None without a contact. Each: rows,
    mean |Δv| and |Δω| of ``sac_action - pp_action`` (m/s, rad/s), the mean ``blend_lambda`` and the mean |Δ| of
    the executed ``action - pp_action``.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``rollout`` | (required) | - | the episode's TensorDict (batch [T]) with ``pp_action``, ``sac_action``, ``action`` (T, 2) and ``blend_lambda`` (T, 1) |
    | ``control_hz`` | (required) | Hz | control ticks per second (``env.control_hz``) |
    | ``decision_period`` | (required) | control ticks | ticks per rollout row (``factories.decision_period`` of the row's config); checked against ``step_count`` where the rollout has it |
    | ``contacts`` | () | - | the episode's contacts, dicts with ``step`` (control tick of the onset) |
    | ``window_s`` | 2.0 | s | span before the first contact that ``before_first_contact`` covers |
    """
    control_hz = V.check_float("control_hz", control_hz, 0.0, low_open=True)
    decision_period = V.check_int("decision_period", decision_period, low=1)
    window_s = V.check_float("window_s", window_s, 0.0, low_open=True)
    a = _rollout_arrays(rollout)
    _check_row_time(rollout, decision_period)
    row_dt_s = decision_period / control_hz
    t = np.arange(len(a["action"])) * row_dt_s
    first = min((int(c["step"]) for c in contacts), default=None)
    first_s = None if first is None else first / control_hz
    before = None if first_s is None else _residual_means(a, (t >= first_s - window_s) & (t < first_s))
    return {"rows": len(t), "row_dt_s": row_dt_s, "duration_s": len(t) * row_dt_s, "contacts": len(contacts),
            "first_contact_s": first_s, "window_s": window_s,
            "episode": _residual_means(a, np.ones(len(t), bool)), "before_first_contact": before}


def _status_of(rollout) -> str | None:
    key = ("next", "privileged", "status")
    if key not in rollout.keys(include_nested=True):
        return None
    return STATUS_NAMES.get(int(rollout[key].reshape(-1)[-1]), "?")


def _held(ax, t: np.ndarray, y: np.ndarray, row_dt_s: float, **style) -> None:
    """``y`` held from each row's time to the next, the last one to the end of its decision."""
    ax.plot(np.append(t, t[-1] + row_dt_s), np.append(y, y[-1]), drawstyle="steps-post", **style)


def _command_panel(ax, t, a: dict, dim: int, label: str, row_dt_s: float) -> None:
    for key, style, name in (("pp_action", {"color": "tab:blue", "ls": "--"}, "Pure Pursuit (pp_action)"),
                             ("sac_action", {"color": "tab:orange", "alpha": 0.8}, "SAC (sac_action)"),
                             ("action", {"color": "black", "lw": 1.6}, "executed blend (action)")):
        _held(ax, t, a[key][:, dim], row_dt_s, label=name, **{"lw": 1.2, **style})
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)


def residual_figure(rollout, path: str | Path, control_hz: float, decision_period: int, *, title: str = "",
                    contacts=(), status: str | None = None, window_s: float = 2.0, note: str = "") -> dict:
    """One episode of a SAC row against time: v (m/s) and omega (rad/s), each with Pure Pursuit's command
    (``pp_action``), SAC's (``sac_action``) and the executed blend (``action``), held over each decision; then the
    blend weight ``blend_lambda`` and the residual's |Δv|, |Δω| (``sac_action - pp_action``). Contacts are red
    vertical lines named by kind, the ``window_s`` before the first one shaded. The title is ``title``, then the
    status (``status``, else the rollout's last ``("next", "privileged", "status")``) and the contact count, then
    ``note`` on a line of its own (e.g. that a replay differs from its row file). Writes a PNG to ``path`` and
    returns :func:`residual_summary` (same parameters)."""
    summary = residual_summary(rollout, control_hz, decision_period, contacts, window_s)
    a, dt = _rollout_arrays(rollout), summary["row_dt_s"]
    t = np.arange(summary["rows"]) * dt
    fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
    _command_panel(axes[0], t, a, 0, "v (m/s)", dt)
    _command_panel(axes[1], t, a, 1, "omega (rad/s)", dt)
    ax, twin = axes[2], axes[2].twinx()
    _held(ax, t, a["blend_lambda"][:, 0], dt, color="tab:green", lw=1.4, label="blend_lambda")
    ax.set_ylim(-0.05, 1.05)
    ax.set_ylabel("blend_lambda (-)")
    residual = np.abs(a["sac_action"] - a["pp_action"])
    _held(twin, t, residual[:, 0], dt, color="tab:purple", lw=1.0, label="|Δv| (m/s)")
    _held(twin, t, residual[:, 1], dt, color="tab:brown", lw=1.0, label="|Δω| (rad/s)")
    twin.set_ylabel("|sac_action - pp_action|")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    _mark_contacts(axes, contacts, control_hz, summary)
    outside = {"loc": "upper left", "bbox_to_anchor": (1.08, 1.0), "fontsize": 8, "frameon": False}
    axes[0].legend(**outside)
    ax.legend(handles=[*ax.get_legend_handles_labels()[0], *twin.get_legend_handles_labels()[0]], **outside)
    status = status if status is not None else _status_of(rollout)
    end = ", ".join(filter(None, [status, f"{len(contacts)} contact(s)"]))
    fig.suptitle("\n".join(filter(None, [f"{title}: {end}" if title else end, note])), fontsize=10)
    save_figure(fig, path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return summary


def _mark_contacts(axes, contacts, control_hz: float, summary: dict) -> None:
    for c in contacts:
        tc = int(c["step"]) / control_hz
        for ax in axes:
            ax.axvline(tc, color="red", lw=1.0, alpha=0.8)
        axes[0].annotate(str(c.get("kind", "contact")), (tc, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(2, -10), textcoords="offset points", color="red", fontsize=8)
    if summary["first_contact_s"] is not None:
        for ax in axes:
            ax.axvspan(max(0.0, summary["first_contact_s"] - summary["window_s"]), summary["first_contact_s"],
                       color="red", alpha=0.07)
