"""What SAC does differently from Pure Pursuit on the episodes a SAC row failed: replay them and plot its residual.

    python recipes/residual_figures.py residuals.row_file=results/eval/full_system_B.json
    python recipes/residual_figures.py residuals.row_file=results/eval/full_system_B.json residuals.episodes=[3,9]

Reads an evaluation row file (``recipes/evaluate.py``'s ``<row>_<map>.json``) of a row with SAC in its action
(``full_system``, ``sac_alone``, ...), replays its failed episodes (or ``residuals.episodes``) with the same row
config, world seed and episode seed, keeping the rollout (``tr_forest.evaluation.replay``), and checks that each
ends as the file says (status, control ticks, collisions), naming what differs where it does not (code revision,
checkpoint, config, versions). Per episode one PNG (``tr_forest.reporting.figures.residual_figure``: v and omega of
Pure Pursuit, SAC and the executed blend, the blend weight and |sac_action - pp_action| against time, contacts
marked), and ``residuals.json`` with each episode's residual numbers, its check, the command and the versions,
under ``residuals.out_dir`` (default ``runs/residuals/<row>_<map>``).
"""

import os
import shlex
import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from tr_forest import validation as V
from tr_forest.evaluation.files import run_environment
from tr_forest.evaluation.replay import (
    episode_indices,
    load_row_file,
    outcome_check,
    replay_episodes,
    replay_row_config,
    row_timing,
)
from tr_forest.evaluation.rows import resolve_path
from tr_forest.io import save_json
from tr_forest.reporting.figures import residual_figure
from tr_forest.validation import ConfigError, exit_on_config_error


def _overrides(value) -> list[str]:
    items = list(value)
    if not all(isinstance(o, str) and "=" in o for o in items):
        raise ConfigError(f"residuals.overrides must be a list of key=value strings (train_sac.yaml keys), "
                          f"got {items}")
    return items


def _relative(path: str | None, cwd: str) -> str | None:
    """``path`` relative to ``cwd`` when it lies inside it (residuals.json holds no machine's absolute paths)."""
    if path is None:
        return None
    rel = os.path.relpath(path, cwd)
    return path if rel.startswith("..") else rel


def _out_dir(r, doc: dict, cwd: str) -> Path:
    out = resolve_path(r.out_dir or f"runs/residuals/{doc['row']}_{doc['map']}", cwd)
    if (out / "residuals.json").exists() and not r.overwrite:
        raise FileExistsError(f"residuals.out_dir {out} already holds a residuals.json: pick another "
                              "residuals.out_dir, or replace it with residuals.overwrite=true")
    return out


def _episode(doc: dict, i: int, result, rollout, spec: dict, overrides: list, out: Path, window_s: float) -> dict:
    """One replayed episode: its check against the file, its figure and its numbers (an entry of residuals.json)."""
    record, task = result.record, result.task
    check = outcome_check(doc, i, record, spec, overrides)
    changed = ", ".join(f"{k} {check['row_file'][k]} -> {check['replay'][k]}" for k in check["differ"])
    png = out / f"{doc['row']}_{doc['map']}_ep{i:02d}.png"
    control_hz, period = row_timing(spec)
    summary = residual_figure(rollout, png, control_hz, period, contacts=record.contacts, status=record.status,
                              title=f"{doc['row']} map {doc['map']}, episode {i} (world {task.world_seed}), replayed",
                              window_s=window_s,
                              note="" if check["matches"] else f"REPLAY DIFFERS FROM THE ROW FILE: {changed}")
    episode = summary["episode"]
    print(f"episode {i}: {record.status}, {record.steps} ticks, {record.collisions} collision(s); "
          f"mean |dv| {episode['mean_abs_dv_mps']:.3f} m/s, |domega| {episode['mean_abs_domega_radps']:.3f} rad/s "
          f"-> {png.name}")
    if not check["matches"]:
        print(f"  WARNING: the replay differs from the row file (row file -> replay: {changed}); "
              + "; ".join(check["why_it_may_differ"]), file=sys.stderr)
    return {"episode": i, "world_seed": task.world_seed, "seed": task.seed, "figure": png.name,
            "failure": record.failure, "contacts": record.contacts, "check": check, "residual": summary}


@hydra.main(config_path="../configs", config_name="residual_figures", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    r = cfg.residuals
    torch.set_num_threads(1)
    window_s = V.check_float("residuals.window_s", r.window_s, 0.0, low_open=True)
    V.check_bool("residuals.overwrite", r.overwrite)
    overrides = _overrides(r.overrides)
    cwd = hydra.utils.get_original_cwd()  # where relative paths start
    doc = load_row_file(resolve_path(r.row_file, cwd), "residuals.row_file")
    indices = episode_indices(doc, None if r.episodes is None else list(r.episodes), "residuals.episodes")
    out = _out_dir(r, doc, cwd)
    spec = replay_row_config(doc, overrides, cwd, "residuals.row_file")
    control_hz, period = row_timing(spec)
    print(f"{doc['row']} map {doc['map']}: replaying episodes {indices} ({period} control tick(s) of "
          f"{1 / control_hz:.3f} s per SAC decision) into {out}")
    episodes = [_episode(doc, i, result, rollout, spec, overrides, out, window_s)
                for i, result, rollout in replay_episodes(doc, indices, spec)]
    matched = sum(e["check"]["matches"] for e in episodes)
    save_json({"row": doc["row"], "map": doc["map"], "row_file": str(r.row_file), "episodes": episodes,
               "replays_matching_row_file": matched, "control_hz": control_hz, "decision_period": period,
               "checkpoint": _relative(spec["checkpoint"], cwd), "checkpoint_sha256": spec["checkpoint_sha256"],
               "settings": OmegaConf.to_container(r, resolve=True),
               "command": "python recipes/residual_figures.py " + shlex.join(sys.argv[1:]),
               "environment": run_environment()}, out / "residuals.json")
    print(f"wrote {len(episodes)} figure(s) and residuals.json to {out}; {matched}/{len(episodes)} replays end as "
          "the row file says" + ("" if indices else " (no failed episode in the row file: nothing to replay)"))


if __name__ == "__main__":
    main()
