"""Trained weights on disk: ``NAME.npz`` (arrays) beside ``NAME.json`` (metadata).

The npz holds ``f1_weights`` (2, N), ``f2_weights`` (n_nodes, 2, M) and the grid axes; the JSON
holds the DMP configuration, the protocol, the seed, the command that produced the file and
the package version. Loading checks every shape against the metadata: a wrong shape or a
corrupt file is a :class:`WeightsError` that says what is wrong, never a silent default.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .config import DmpConfig
from .mixing import NodeGrid

DEFAULT_WEIGHTS_NAME = "paper_grid"


class WeightsError(ValueError):
    """A weights file is missing, corrupt, or does not fit the model."""


@dataclass
class TrainedWeights:
    """f1 (shared by every goal and load) and one f2 per grid node."""

    f1: np.ndarray  # (2, N)
    f2: np.ndarray  # (n_nodes, 2, M), node order of NodeGrid
    grid: NodeGrid
    config: DmpConfig = field(default_factory=DmpConfig)
    metadata: dict = field(default_factory=dict)
    path: Path | None = None

    def __post_init__(self):
        self.f1 = np.asarray(self.f1, dtype=float)
        self.f2 = np.asarray(self.f2, dtype=float)
        expect_f1 = (2, self.config.n_f1)
        expect_f2 = (self.grid.n_nodes, 2, self.config.n_f2)
        if self.f1.shape != expect_f1:
            raise WeightsError(f"f1 weights must have shape {expect_f1}, got {self.f1.shape}")
        if self.f2.shape != expect_f2:
            raise WeightsError(f"f2 weights must have shape {expect_f2} (nodes, DOFs, basis), "
                               f"got {self.f2.shape}")
        for name, w in (("f1", self.f1), ("f2", self.f2)):
            if not np.all(np.isfinite(w)):
                raise WeightsError(f"{name} weights contain NaN or infinity")

    def mixed_f2(self, goal_m, load_kg: float, *, extrapolate: bool = False) -> np.ndarray:
        """Trilinear mixture of the node f2 weights for one goal and load, (2, M); eq. (8)."""
        b = self.grid.coefficients(goal_m[0], goal_m[1], load_kg, extrapolate=extrapolate)
        return np.tensordot(b, self.f2, axes=1)

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``path`` (.npz) and its .json atomically (temp file + rename)."""
        path = Path(path).with_suffix(".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = dict(f1_weights=self.f1, f2_weights=self.f2, grid_xs=np.array(self.grid.xs),
                      grid_ys=np.array(self.grid.ys), grid_loads_kg=np.array(self.grid.loads_kg))
        meta = dict(self.metadata)
        meta["dmp_config"] = self.config.to_dict()
        meta["grid"] = dict(xs=list(self.grid.xs), ys=list(self.grid.ys),
                            loads_kg=list(self.grid.loads_kg))
        atomic_write(path, lambda f: np.savez(f, **arrays))
        atomic_write(path.with_suffix(".json"),
                     lambda f: f.write(json.dumps(meta, indent=2, sort_keys=True).encode()))
        self.path = path
        return path


def atomic_write(path: Path, write) -> None:
    """Write through ``write(binary_file)`` to a temp file in the same folder, then rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def display_path(path) -> str:
    """``path`` relative to the working directory when it lies below it (results files stay
    machine-independent), else absolute."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(p)


def default_weights_path() -> Path:
    from .arm import models_dir
    return models_dir() / "weights" / f"{DEFAULT_WEIGHTS_NAME}.npz"


def load_weights(path: str | os.PathLike | None = None) -> TrainedWeights:
    """Load and validate a weights file (default: the shipped ``models/weights/paper_grid``)."""
    path = Path(path) if path is not None else default_weights_path()
    if path.suffix != ".npz":
        path = path.with_suffix(".npz")
    meta_path = path.with_suffix(".json")
    if not path.exists():
        raise WeightsError(f"weights file {path} does not exist")
    if not meta_path.exists():
        raise WeightsError(f"weights metadata {meta_path} is missing (it records the protocol)")
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise WeightsError(f"weights metadata {meta_path} is corrupt: {e}") from None
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise WeightsError(f"weights file {path} is corrupt: {e}") from None
    missing = {"f1_weights", "f2_weights", "grid_xs", "grid_ys", "grid_loads_kg"} - set(arrays)
    if missing:
        raise WeightsError(f"weights file {path} lacks arrays {sorted(missing)}")
    try:
        config = DmpConfig(**meta.get("dmp_config", {}))
        grid = NodeGrid(tuple(arrays["grid_xs"].tolist()), tuple(arrays["grid_ys"].tolist()),
                        tuple(arrays["grid_loads_kg"].tolist()))
    except (TypeError, ValueError) as e:
        raise WeightsError(f"weights file {path}: bad configuration or grid: {e}") from None
    try:
        return TrainedWeights(f1=arrays["f1_weights"], f2=arrays["f2_weights"], grid=grid,
                              config=config, metadata=meta, path=path)
    except WeightsError as e:
        raise WeightsError(f"weights file {path}: {e}") from None
