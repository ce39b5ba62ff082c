"""Write the evaluation report (``results/REPORT.md``) from the row files of ``recipes/evaluate.py``.

    python recipes/report.py
    python recipes/report.py report.eval_dir=runs/main/eval report.out=runs/main/REPORT.md report.print=[table1]

Every claim of the paper beside ours with a verdict (agree / disagree / cannot tell, on intervals;
``tr_forest.reporting.paper``), where the paper contradicts itself, our own targets, Tables 1-4, the segmentation
table, the failure classes, the trajectory, training-curve and segmentation figures, and the commands, seeds,
versions and hardware of the row files (``tr_forest.reporting.report``, ``tr_forest.reporting.figures``). Rows or
maps not evaluated are reported missing. Row files from several code revisions are refused
(``report.require_one_commit``). ``report.readme=README.md`` also rewrites the README's results table.
``report.seeds`` adds a "Training seeds" section: each training seed's row, the mean ± std across seeds, the
interquartile mean with its stratified bootstrap interval and the worst seed against our target
(``tr_forest.evaluation.aggregate``).
"""

import shlex
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from tr_forest.evaluation.files import load_results
from tr_forest.io import save_text
from tr_forest.reporting.figures import segmentation_examples, training_curves, trajectory_figures
from tr_forest.reporting.report import build_report, check_seeds_block, readme_with_results
from tr_forest.validation import ConfigError, exit_on_config_error

TABLES = ("table1", "table2", "table3", "table4", "claims", "failures", "segmentation", "results", "seeds")


@hydra.main(config_path="../configs", config_name="report", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    r = OmegaConf.to_container(cfg.report, resolve=True)
    unknown = [t for t in r["print"] if t not in TABLES]
    if unknown:
        raise ConfigError(f"report.print: unknown tables {unknown}; allowed: {list(TABLES)}")
    check_seeds_block(r)  # report.seeds, report.seed_bootstrap: refused before any figure is drawn
    eval_dir = Path(hydra.utils.to_absolute_path(r["eval_dir"]))
    results = load_results(eval_dir) if eval_dir.is_dir() else {}
    if not results:
        raise FileNotFoundError(f"report.eval_dir={str(eval_dir)!r} holds no row files of recipes/evaluate.py")
    for src in r["segmentation_metrics"].values():
        if "file" in src:
            src["file"] = hydra.utils.to_absolute_path(src["file"])
    out = Path(hydra.utils.to_absolute_path(r["out"]))
    fig_dir = Path(hydra.utils.to_absolute_path(r["figures_dir"]))
    fig_dir.mkdir(parents=True, exist_ok=True)
    known = list(r["labels"])
    figures = {}
    if r["figures"]["trajectories"]:
        figures["trajectories"] = trajectory_figures(results, known, r["maps"], r["labels"], fig_dir)
    if r["figures"]["training_curves"]:
        figures["training_curves"] = training_curves(results, known, fig_dir, out.parent,
                                                     OmegaConf.to_container(cfg.curve, resolve=True))
    if r["figures"]["segmentation"]:
        seed = min(doc["episodes"][0]["map_seed"] for doc in results.values())
        path = fig_dir / "segmentation_examples.png"
        perception = OmegaConf.to_container(cfg.perception, resolve=True)
        ious = segmentation_examples(perception, r["figures"]["segmentation"], r["maps"], seed, path)
        figures["segmentation"] = (path, ious)
    command = "python recipes/report.py " + shlex.join(sys.argv[1:])
    try:
        report = build_report(results, r, out, command, figures, reward=OmegaConf.to_container(cfg.reward))
    except ValueError as err:  # row files of several code revisions
        raise ConfigError(f"report.eval_dir: {err}") from err
    save_text(report["markdown"], out)
    if r["readme"]:
        readme = Path(hydra.utils.to_absolute_path(r["readme"]))
        save_text(readme_with_results(readme.read_text(), report["results"]), readme)
        print(f"updated the results table of {readme}")
    for name in r["print"]:
        print(report[name], end="\n\n")
    print(f"wrote {out} from {len(results)} row files of {eval_dir}")


if __name__ == "__main__":
    main()
