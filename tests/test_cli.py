"""tr-forest console script: every option documented in --help; preview lays out every map's aspect ratio."""

import argparse

import pytest

from tr_forest.cli import build_parser, main


def test_every_option_has_help_text():
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(subparsers.choices) == {"preview", "drive"}
    for name, sub in subparsers.choices.items():
        assert sub.description, name
        for action in sub._actions:
            assert action.help and len(action.help) > 10, (name, action.dest)


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_preview_for_every_map(map_name, tmp_path):
    from PIL import Image

    out = tmp_path / f"p{map_name}.png"
    assert main(["preview", "--map", map_name, "--seed", "3", "--out", str(out)]) == 0
    w, h = Image.open(out).size
    assert 1.2 < w / h < 2.6  # neither squashed nor a strip, whatever the map's own aspect ratio
