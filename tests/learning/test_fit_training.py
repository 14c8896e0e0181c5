"""The Gauss-Newton stage on Drake rollouts: ``train --only fit`` lowers the mixture's error at
its contexts and on goals between them, records what it did, refuses bad combinations in one
line, and an interrupted fit resumes to the same weights bit for bit."""

import json

import numpy as np
import pytest

from dmp_drake import cli
from dmp_drake.arm.loading import load_model
from dmp_drake.arm.parsing import models_dir
from dmp_drake.learning import training
from dmp_drake.learning.fit import FitSettings, MixtureFit, fit_contexts
from dmp_drake.learning.training import PROTOCOLS, Trainer
from dmp_drake.learning.weights import load_weights
from dmp_drake.sim.parallel import ParallelEngine
from dmp_drake.studies.reproduce import mixture_batch

pytestmark = pytest.mark.slow

ARM = load_model("planar2")
NODES8 = str(models_dir() / "weights" / "planar2_nodes8" / "nodes8.npz")
SMALL = FitSettings(iterations=2, points=2, loads=2)


def _max_error(weights, goals, loads):
    with ParallelEngine(workers=2, arm=ARM, config=weights.config) as e:
        out = e.run(mixture_batch(weights, goals, loads))
    return float(out.error_m.max()), float(out.hold_error_m.max())


def test_train_only_fit_lowers_the_error_at_and_between_the_contexts(tmp_path, capsys):
    source = load_weights(NODES8, ARM)
    code = cli.main(["train", "--model", "planar2", "--only", "fit", "--f2-from", NODES8,
                     "--fit-iterations", "2", "--fit-points", "2", "--fit-loads", "2",
                     "--out", str(tmp_path), "--name", "fit", "--workers", "2"])
    assert code == 0
    fitted = load_weights(tmp_path / "fit.npz", ARM)
    meta = json.loads((tmp_path / "fit.json").read_text())
    goals, loads = fit_contexts(source.grid, SMALL)
    before, after = _max_error(source, goals, loads), _max_error(fitted, goals, loads)
    # the extent's 8 corners lie beyond nodes8's nodes, where it is worst (0.66 mm at T)
    assert before[0] > 5e-4 and after[0] < 0.6 * before[0] and after[1] <= before[1]
    last = meta["fit"]["history"][-1]
    assert last["max_error_mm"] == pytest.approx(1e3 * after[0], rel=1e-6)
    assert meta["fit"]["contexts"] == 8 and meta["fit"]["rollouts"] >= 2 * 8 * 26
    assert meta["training_rollouts"] == source.metadata["training_rollouts"] + \
        meta["fit"]["rollouts"]
    assert meta["fitted_from"]["command"] == source.metadata["command"]
    assert meta["fitted_from"]["mixing"] == "residual" == fitted.mixing
    assert meta["training_seconds"] == pytest.approx(
        source.metadata["training_seconds"] + meta["fit"]["seconds"], abs=0.2)
    assert meta["prefit_node_error_m"] is None and "node_error_m" not in meta
    assert fitted.grid == source.grid and np.array_equal(fitted.f1, source.f1)
    # between the contexts: the centre of the extent and a point off the lattice
    mid = np.array([[0.375, 0.0], [0.31, 0.02]])
    m_before, m_after = _max_error(source, mid, [0.45, 0.4]), _max_error(fitted, mid, [0.45, 0.4])
    assert m_after[0] < 5e-4 and m_after[1] < 5e-4, (m_before, m_after)


@pytest.mark.parametrize("argv, words", [
    (["--only", "fit", "--fit-iterations", "1"], "needs --f2-from"),
    (["--only", "fit", "--f2-from", NODES8], "needs --f2-from PATH and --fit-iterations"),
    (["--only", "f1", "--fit-iterations", "1"], "not with --only f1"),
    (["--f2-from", NODES8, "--fit-iterations", "1"], "goes with --only fit"),
    (["--only", "fit", "--f2-from", NODES8, "--fit-iterations", "1", "--grid", "x=0.3,0.4"],
     "takes f1 and the grid"),
    (["--only", "fit", "--f2-from", NODES8, "--fit-iterations", "101"], "fit-iterations"),
    (["--fit-points", "5"], "give --fit-iterations"),
])
def test_bad_fit_options_are_one_line_and_exit_2(tmp_path, capsys, argv, words):
    with pytest.raises(SystemExit) as e:
        code = cli.main(["train", "--model", "planar2", "--out", str(tmp_path)] + argv)
        raise SystemExit(code)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    # argparse's own refusals (a bound) print the usage first, then the one line
    assert words in err[-1] and err[-1].startswith("dmp-drake")
    assert len(err) == 1 or err[0].startswith("usage:")
    assert not list(tmp_path.iterdir())


def test_a_fit_keeps_the_mixing_of_the_weights_it_fits(tmp_path):
    paper = str(models_dir() / "weights" / "paper_grid.npz")
    code = cli.main(["train", "--model", "planar2", "--only", "fit", "--f2-from", paper,
                     "--fit-iterations", "1", "--fit-points", "2", "--fit-loads", "2",
                     "--out", str(tmp_path), "--workers", "2"])
    assert code == 0
    fitted = load_weights(tmp_path / "paper_grid_fit.npz", ARM)
    meta = json.loads((tmp_path / "paper_grid_fit.json").read_text())
    assert fitted.mixing == "multilinear" == meta["fitted_from"]["mixing"]
    assert meta["training_rollouts"] is None  # the paper grid's file does not record its own
    source = load_weights(paper, ARM)
    goals, loads = fit_contexts(source.grid, FitSettings(iterations=1, points=2, loads=2))
    assert _max_error(fitted, goals, loads)[0] < _max_error(source, goals, loads)[0]


class _Interrupted(MixtureFit):
    def run(self, engine, *, on_iteration=None):
        def stop(fit):
            on_iteration(fit)
            raise KeyboardInterrupt
        return super().run(engine, on_iteration=stop)


def test_an_interrupted_fit_resumes_to_the_same_weights(tmp_path, monkeypatch):
    source = load_weights(NODES8, ARM)
    proto = PROTOCOLS["fast"]

    def trainer(out):
        return Trainer(proto, out, arm=ARM, grid=source.grid, workers=2, fit=SMALL,
                       source_metadata=source.metadata)
    whole = trainer(tmp_path / "a").train(only="fit", f1_init=source.f1, nodes_init=source.f2)
    with monkeypatch.context() as m:
        m.setattr(training, "MixtureFit", _Interrupted)
        with pytest.raises(KeyboardInterrupt):
            trainer(tmp_path / "b").train(only="fit", f1_init=source.f1, nodes_init=source.f2)
    assert (tmp_path / "b" / "fast_grid.checkpoint.npz").exists()
    resumed = trainer(tmp_path / "b").train(resume=True, only="fit", f1_init=source.f1,
                                            nodes_init=source.f2)
    assert np.array_equal(resumed.f2, whole.f2)
    timeless = [{k: v for k, v in w.metadata["fit"].items() if k != "seconds"}
                for w in (resumed, whole)]
    assert timeless[0] == timeless[1]
    assert not (tmp_path / "b" / "fast_grid.checkpoint.npz").exists()
    # a different fit setting does not resume that checkpoint's stage
    with monkeypatch.context() as m:
        m.setattr(training, "MixtureFit", _Interrupted)
        with pytest.raises(KeyboardInterrupt):
            trainer(tmp_path / "c").train(only="fit", f1_init=source.f1, nodes_init=source.f2)
    for other in (Trainer(proto, tmp_path / "c", arm=ARM, grid=source.grid, workers=2,
                          fit=FitSettings(iterations=3, points=2, loads=2)),
                  Trainer(proto, tmp_path / "c", arm=ARM, grid=source.grid, workers=2, fit=SMALL,
                          mixing="multilinear")):  # its residuals are of residual mixing
        with pytest.raises(training.CheckpointError, match="different settings"):
            other.train(resume=True, only="fit", f1_init=source.f1, nodes_init=source.f2)
