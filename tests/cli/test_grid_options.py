"""train --grid / --extent / --mixing: the grid they declare, and one clear line for bad values."""

import argparse

import pytest

from dmp_drake.arm.loading import load_model
from dmp_drake.cli.parser import build_parser
from dmp_drake.cli.train import grid_from_args, training_mixing
from dmp_drake.errors import UsageError

ARM = load_model("planar2")


def _args(*argv):
    return build_parser().parse_args(["train", *argv])


def test_grid_options_replace_the_named_axes_and_keep_the_extent():
    args = _args("--grid", "x=0.28,0.47", "--grid", "y=-0.035,0.035")
    assert training_mixing(args) == "residual"  # new trainings mix residual by default
    grid = grid_from_args(args, ARM)
    assert grid.goal_axes == ((0.28, 0.47), (-0.035, 0.035)) and grid.loads_kg == (0.3, 0.6)
    assert grid.extent == ((0.25, 0.5), (-0.05, 0.05), (0.3, 0.6)) and grid.n_nodes == 8
    wide = grid_from_args(_args("--grid", "x=0.3,0.4", "--extent", "x=0.3,0.4"), ARM)
    assert wide.extent[0] == (0.3, 0.4)
    assert grid_from_args(_args(), ARM) is None
    assert _args("--mixing", "multilinear").mixing == "multilinear"


@pytest.mark.parametrize("argv, words", [
    (["--grid", "x=0.3,0.2"], "strictly increasing"),
    (["--grid", "q=0.3"], "'q' is no axis of planar2"),
    (["--grid", "x=0.2,0.3"], "must lie inside its extent"),
    (["--grid", "x=a"], "expected AXIS=V,V,..."),
    (["--grid", "x"], "expected AXIS=V,V,..."),
    (["--extent", "x=0.3"], "expected AXIS=LO,HI"),
    (["--extent", "y=0.1,-0.1"], "lo < hi"),
    (["--grid", "loads=0.3,inf"], "finite"),
])
def test_bad_grid_options_are_one_usage_error(argv, words):
    with pytest.raises(UsageError, match=words.replace("(", r"\(").replace(".", r"\.")):
        grid_from_args(_args(*argv), ARM)


def test_a_bad_mixing_name_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["train", "--mixing", "cubic"])
    assert e.value.code == 2 and "invalid choice" in capsys.readouterr().err
    assert isinstance(build_parser().parse_args(["reproduce"]), argparse.Namespace)
