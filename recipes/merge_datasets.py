"""Merge trail datasets written by ``recipes/make_dataset.py`` into one (e.g. splits rendered in parallel).

    python recipes/merge_datasets.py data/trailseg data/trailseg_train data/trailseg_eval [--overwrite]

Frames keep their split, map, seed and info; a world found in two different splits is an error. The merged
manifest's ``attrs.merged_from`` keeps each input's folder and generator settings.
"""

import argparse

from tr_forest.segmenters.dataset import merge_datasets


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="dataset folder to write")
    ap.add_argument("inputs", nargs="+", help="dataset folders to merge, in this order")
    ap.add_argument("--overwrite", action="store_true", help="replace a dataset already in OUT")
    args = ap.parse_args()
    manifest = merge_datasets(args.out, args.inputs, overwrite=args.overwrite)
    print(f"wrote {manifest}")


if __name__ == "__main__":
    main()
