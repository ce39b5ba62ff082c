"""Score a training run's actor snapshots on validation worlds and keep the best one.

    python recipes/select_snapshot.py select.run_dir=runs/sac/<exp>/<time> select.episodes=10

Writes ``<run_dir>/snapshot_selection.json`` (per snapshot: success and collisions per map and pooled; the
choice, the command and the settings; written again as each snapshot's episodes are all in, with ``complete``
false until the last, so a selection killed after hours keeps what it scored) and, with ``select.copy_best``,
``<run_dir>/actor_best.pt``. With
``select.reuse_scored=true`` the snapshots an earlier selection scored with the same settings are not driven
again; ``select.package_dir=artifacts/full_system`` copies the choice there with the run's config, history, curve
and the selection table. How the best
is chosen and which worlds validate: ``tr_forest/evaluation/snapshots.py``.
"""

import shutil
import sys
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

from tr_forest import validation as V
from tr_forest.evaluation.snapshots import (
    best_snapshot,
    check_validation_worlds,
    package_selection,
    plot_validation_curve,
    reusable_rows,
    score_snapshots,
    shortlist_from_history,
)
from tr_forest.io import save_json
from tr_forest.validation import exit_on_config_error


@hydra.main(config_path="../configs", config_name="select_snapshot", version_base=None)
@exit_on_config_error
def main(cfg: DictConfig) -> None:
    s = cfg.select
    torch.set_num_threads(1)
    V.check_int("select.episodes", s.episodes, low=1)
    V.check_int("select.workers", s.workers, low=1)
    V.check_int("select.seed", s.seed, low=0)
    V.check_bool("select.copy_best", s.copy_best)
    V.check_bool("select.reuse_scored", s.reuse_scored)
    V.check_bool("select.package_overwrite", s.package_overwrite)
    check_validation_worlds(s.world_seed_first, s.episodes)
    run_dir = Path(hydra.utils.to_absolute_path(s.run_dir))
    if s.frames is not None and s.shortlist is not None:
        raise V.ConfigError("select.frames and select.shortlist narrow the snapshots two ways: set one of them")
    shortlist = None
    frames = None if s.frames is None else [V.check_int("select.frames[]", f, low=1) for f in s.frames]
    if s.shortlist is not None:
        shortlist = shortlist_from_history(run_dir, s.shortlist)
        frames = [e["frames"] for e in shortlist]
        print("shortlisted by the run's own evaluations: " + ", ".join(
            f"{e['frames']} ({e['success_rate']:.2f}, {e['collisions_per_episode']:.2f} coll/ep)" for e in shortlist))
    settings = OmegaConf.to_container(s, resolve=True)
    scored = reusable_rows(run_dir, settings) if s.reuse_scored else []
    if scored:
        print("kept from the earlier selection (same settings, same files): "
              + ", ".join(str(r["frames"]) for r in scored))
    command = " ".join(["python", "recipes/select_snapshot.py", *sys.argv[1:]])

    def save(table: list[dict], complete: bool) -> dict:
        # written after every scored snapshot too, so a killed selection keeps them for select.reuse_scored=true
        best = best_snapshot(table)
        save_json({"best": best, "snapshots": table, "shortlist": shortlist, "settings": settings,
                   "complete": complete, "command": command}, run_dir / "snapshot_selection.json")
        return best

    table = score_snapshots(run_dir, list(s.maps), s.episodes, s.world_seed_first, s.seed, s.workers,
                            list(s.overrides), frames, scored, on_snapshot=lambda t: save(t, complete=False))
    best = save(table, complete=True)
    for row in table:
        mark = "  <- best" if row is best else ""
        per_map = ", ".join(f"{m} {row[f'success_{m}']:.2f}" for m in s.maps)
        print(f"{row['frames']:>8} frames: success {row['success']:.3f} ({per_map}), collisions "
              f"{row['collisions_per_episode']:.2f}/ep{mark}")
    # the run's own curve settings (t_c's K, epsilon, sigma^2); keys it predates take plot_training_curve's defaults
    curve_cfg = OmegaConf.to_container(OmegaConf.load(run_dir / "config.yaml").get("curve", {}), resolve=True)
    curve = plot_validation_curve(run_dir, table, list(s.maps), curve_cfg)
    if curve is not None:
        print(f"training curve with validation success per map: {curve}")
    if s.copy_best:
        shutil.copyfile(run_dir / best["checkpoint"], run_dir / "actor_best.pt")
        print(f"best: {best['checkpoint']} -> {run_dir / 'actor_best.pt'}")
    if s.package_dir is not None:
        out = Path(hydra.utils.to_absolute_path(s.package_dir))
        written = package_selection(run_dir, best, out, s.package_overwrite)
        print(f"packaged {best['checkpoint']} as {out / 'actor.pt'} with " + ", ".join(p.name for p in written[1:]))


if __name__ == "__main__":
    main()
