"""``dmp-drake train``: f1, then the f2 grid, with progress, checkpoints and ``--resume``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .output import executor, print_json


def protocol_from_args(args):
    """The protocol of ``--protocol`` with the trial/update overrides and the optimiser."""
    from dataclasses import replace
    from ..errors import UsageError
    from ..learning.training import PROTOCOLS
    proto = PROTOCOLS[args.protocol]
    overrides = {k: getattr(args, k) for k in ("f1_trials", "f1_updates", "f2_trials", "f2_updates")
                 if getattr(args, k, None) is not None}
    if getattr(args, "episodic", False):
        overrides["episodic"] = True
    if overrides:
        proto = replace(proto, name=f"{proto.name}+custom", **overrides)
    optimizer = getattr(args, "optimizer", "pi2")
    if optimizer != "pi2":
        if overrides.get("episodic") and optimizer != "pibb":
            raise UsageError("--episodic is PI^BB; it cannot go with --optimizer " + optimizer)
        proto = replace(proto, name=f"{proto.name}+{optimizer}", optimizer=optimizer)
    return proto


def _f1_start(args, arm):
    """(f1 to train the grid with, f1 to start PI2 from), from --f1-from / --f1-from-demo."""
    from ..errors import UsageError
    from ..learning.weights import load_weights
    if args.f1_from and args.f1_from_demo:
        raise UsageError("--f1-from and --f1-from-demo exclude each other")
    if args.only == "f2" and not args.f1_from:
        raise UsageError("--only f2 needs --f1-from PATH (the f1 to train the grid with)")
    f1_init = load_weights(args.f1_from, arm).f1 if args.f1_from else None
    f1_start = None
    if args.f1_from_demo:
        from ..core.config import DmpConfig
        from ..learning.demo import fit_f1_from_demo, load_demo_csv
        t_s, y = load_demo_csv(args.f1_from_demo, ndof=arm.n_joints)
        f1_start = fit_f1_from_demo(t_s, y, DmpConfig(), start=arm.start_rad)
    return f1_init, f1_start


def _values(text: str, option: str, count: int | None = None) -> tuple[str, tuple]:
    """(axis, numbers) of ``AXIS=V,V,...``; UsageError naming ``option`` otherwise."""
    import math
    from ..errors import UsageError
    axis, sep, rest = text.partition("=")
    try:
        values = tuple(float(v) for v in rest.split(",")) if sep and rest else ()
    except ValueError:
        values = ()
    if not values or not all(math.isfinite(v) for v in values) or (
            count is not None and len(values) != count):
        what = "LO,HI" if count == 2 else "V,V,..."
        raise UsageError(f"{option} {text!r}: expected AXIS={what} with finite numbers")
    return axis.strip(), values


def grid_from_args(args, arm):
    """The grid to train: the model's, with the nodes of ``--grid`` and the intervals of
    ``--extent`` on the axes they name (None when neither is given)."""
    from ..core.grid import NodeGrid
    from ..errors import UsageError
    grid_opts, extent_opts = getattr(args, "grid", None), getattr(args, "extent", None)
    if not grid_opts and not extent_opts:
        return None
    names = [*arm.axis_names, "loads"]
    axes = dict(zip(names, arm.grid.axes))
    extent = dict(zip(names, arm.grid.extent))
    for option, given, target, count in (("--grid", grid_opts, axes, None),
                                         ("--extent", extent_opts, extent, 2)):
        for text in given or ():
            axis, values = _values(text, option, count)
            if axis not in names:
                raise UsageError(f"{option} {text!r}: {axis!r} is no axis of {arm.name} "
                                 f"({', '.join(names)})")
            target[axis] = values
    try:
        return NodeGrid(tuple(axes[n] for n in names[:-1]), axes["loads"],
                        extent=tuple(extent[n] for n in names))
    except ValueError as e:
        raise UsageError(f"--grid/--extent: {e}") from None


def _fit_inputs(args, arm, grid, f1_init):
    """(fit settings, grid, f1, node f2, the source's weights) of the Gauss-Newton stage, from
    --fit-* and, for --only fit, --f2-from (its f1, grid, configuration and nodes)."""
    from ..errors import UsageError
    from ..learning.fit import FitSettings
    from ..learning.weights import load_weights
    if not args.fit_iterations and (args.fit_points or args.fit_loads):
        raise UsageError("--fit-points and --fit-loads shape the fit: give --fit-iterations N")
    fit = FitSettings(iterations=args.fit_iterations, points=args.fit_points or 0,
                      loads=args.fit_loads or 3)
    if args.only == "f1" and fit.iterations:
        raise UsageError("--fit-iterations fits the f2 grid: not with --only f1")
    if args.f2_from and args.only != "fit":
        raise UsageError("--f2-from goes with --only fit")
    if args.only != "fit":
        return fit, grid, f1_init, None, None
    if not args.f2_from or not fit.iterations:
        raise UsageError("--only fit needs --f2-from PATH and --fit-iterations N")
    if grid is not None or args.f1_from or args.f1_from_demo:
        raise UsageError("--only fit takes f1 and the grid from --f2-from: no --grid, "
                         "--extent, --f1-from or --f1-from-demo")
    source = load_weights(args.f2_from, arm)
    return fit, source.grid, source.f1, source.f2, source


def training_mixing(args, source=None) -> str:
    """--mixing, else residual for new trainings and the source's mixing for --only fit."""
    if args.mixing:
        return args.mixing
    return "residual" if source is None else source.grid.mixing


def cmd_train(args) -> int:
    from ..arm.loading import load_model
    from ..io.provenance import command_line
    from ..learning.training import Trainer
    from ..learning.weights import display_path
    arm = load_model(args.model)
    proto = protocol_from_args(args)
    grid = grid_from_args(args, arm)
    f1_init, f1_start = (None, None) if args.only == "fit" else _f1_start(args, arm)
    fit, grid, f1_init, nodes_init, source = _fit_inputs(args, arm, grid, f1_init)
    name, mixing, extra = args.name, training_mixing(args, source), {}
    if source is not None:  # --only fit: the source's configuration and stem
        name = name or f"{Path(args.f2_from).stem}_fit"
        extra = dict(config=source.config, source_metadata=dict(
            source.metadata, path=display_path(source.path), mixing=source.grid.mixing))
    pool, workers, close = executor(args)
    trainer = Trainer(proto, Path(args.out), arm=arm, name=name, seed=args.seed,
                      workers=workers, executor=pool, command=command_line(),
                      force=args.force, f1_start=f1_start,
                      checkpoint_every_s=args.checkpoint_every, grid=grid,
                      mixing=mixing, fit=fit, **extra)
    args._interrupt_hint = (f"the checkpoint {trainer.checkpoint_path} keeps every finished "
                            "update: rerun with --resume to continue")
    t0 = time.perf_counter()
    try:
        weights = trainer.train(resume=args.resume, restart=args.restart, only=args.only,
                                f1_init=f1_init, nodes_init=nodes_init)
    finally:
        close()
    meta = weights.metadata
    errors = {}
    pre = "prefit_" if meta.get("fit") else ""  # the nodes' own errors, before any fit
    if meta.get(f"{pre}node_error_m"):
        e = np.array(meta[f"{pre}node_error_m"], dtype=float)
        hold = np.array(meta[f"{pre}node_hold_error_m"], dtype=float)
        errors = dict(max_node_error_m=float(np.nanmax(e)), median_node_error_m=float(
            np.nanmedian(e)), max_node_hold_error_m=float(np.nanmax(hold)))
    seconds = time.perf_counter() - t0
    protocol = (meta.get("protocol") or {}).get("name", proto.name)
    if args.json:
        print_json(dict(weights=display_path(weights.path), protocol=protocol, seed=meta["seed"],
                        model=arm.name, nodes=weights.grid.n_nodes, mixing=weights.mixing,
                        rollouts=meta.get("training_rollouts"), seconds=round(seconds, 1),
                        **errors))
        return 0
    print(f"wrote {display_path(weights.path)} and its .json ({arm.name}, {protocol} protocol, "
          f"seed {meta['seed']}, {weights.grid.n_nodes} f2 nodes mixed {weights.mixing}, "
          f"{meta.get('training_rollouts')} rollouts, {seconds:.0f} s)")
    if meta.get("fit"):
        fit, last = meta["fit"], meta["fit"]["history"][-1]
        print(f"fit over {fit['contexts']} contexts ({fit['rollouts']} rollouts): max error at "
              f"T {fit['start_max_error_mm']:.3f} -> {last['max_error_mm']:.3f} mm, at T + 1 s "
              f"{fit['start_max_hold_error_mm']:.3f} -> {last['max_hold_error_mm']:.3f} mm")
    if errors:
        print(f"per node{', before the fit' if pre else ''}, the kept weights: error at T max "
              f"{1e3 * errors['max_node_error_m']:.3f} mm, median "
              f"{1e3 * errors['median_node_error_m']:.3f} mm; at T + 1 s max "
              f"{1e3 * errors['max_node_hold_error_m']:.3f} mm")
    print(f"next: dmp-drake reproduce --model {args.model} --weights "
          f"{display_path(weights.path)}")
    return 0
