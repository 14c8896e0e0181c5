"""Mixing coefficients b of eq. (8) by trilinear interpolation in (x, y, load), paper Fig. 3(f).

The grid nodes are the Cartesian product ``xs x ys x loads``; node (i, j, l) has the flat index
``(i * len(ys) + j) * len(loads) + l`` (C order). For a query inside the grid, b has at most 8
non-zero entries (the corners of the surrounding cell), all in [0, 1], summing to 1; each is the
volume of the opposite sub-cuboid, b_i = 1 - v_i in the paper's wording.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DmpDrakeError


class OutsideGridError(DmpDrakeError, ValueError):
    """A query lies outside the trained grid and extrapolation was not asked for."""


@dataclass(frozen=True)
class NodeGrid:
    """The trained grid: goal x (m), goal y (m) and load (kg) axes, each strictly increasing."""

    xs: tuple[float, ...]
    ys: tuple[float, ...]
    loads_kg: tuple[float, ...]

    def __post_init__(self):
        for name, axis in (("xs", self.xs), ("ys", self.ys), ("loads_kg", self.loads_kg)):
            a = np.asarray(axis, dtype=float)
            if a.ndim != 1 or a.size < 2 or np.any(np.diff(a) <= 0):
                raise ValueError(f"grid axis {name} needs >= 2 strictly increasing values, "
                                 f"got {axis}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return len(self.xs), len(self.ys), len(self.loads_kg)

    @property
    def n_nodes(self) -> int:
        return int(np.prod(self.shape))

    def nodes(self) -> np.ndarray:
        """All nodes as rows (x_m, y_m, load_kg), in flat-index order."""
        gx, gy, gl = np.meshgrid(self.xs, self.ys, self.loads_kg, indexing="ij")
        return np.stack([gx.ravel(), gy.ravel(), gl.ravel()], axis=1)

    def contains(self, x_m: float, y_m: float, load_kg: float, tol: float = 1e-9) -> bool:
        return all(a[0] - tol <= v <= a[-1] + tol for v, a in
                   ((x_m, self.xs), (y_m, self.ys), (load_kg, self.loads_kg)))

    def coefficients(self, x_m: float, y_m: float, load_kg: float, *,
                     extrapolate: bool = False) -> np.ndarray:
        """Trilinear mixing coefficients b (length ``n_nodes``) for one query."""
        query = np.array([x_m, y_m, load_kg], dtype=float)
        if not np.all(np.isfinite(query)):
            raise ValueError(f"mixing query must be finite, got {query.tolist()}")
        if not extrapolate and not self.contains(x_m, y_m, load_kg):
            raise OutsideGridError(
                f"goal ({x_m:.4f}, {y_m:.4f}) m with load {load_kg:.3f} kg lies outside the "
                f"trained grid x in [{self.xs[0]}, {self.xs[-1]}] m, y in [{self.ys[0]}, "
                f"{self.ys[-1]}] m, load in [{self.loads_kg[0]}, {self.loads_kg[-1]}] kg")
        cells, fractions = [], []
        for v, axis in zip(query, (self.xs, self.ys, self.loads_kg)):
            a = np.asarray(axis, dtype=float)
            i = int(np.clip(np.searchsorted(a, v, side="right") - 1, 0, a.size - 2))
            cells.append(i)
            fractions.append((v - a[i]) / (a[i + 1] - a[i]))
        b = np.zeros(self.shape)
        for corner in np.ndindex(2, 2, 2):
            weight = 1.0
            for d in range(3):
                weight *= fractions[d] if corner[d] else 1.0 - fractions[d]
            b[cells[0] + corner[0], cells[1] + corner[1], cells[2] + corner[2]] += weight
        return b.ravel()


#: The paper's grid (SPEC section 3): 6 x 3 goals, 50 mm apart, and 2 loads.
PAPER_GRID = NodeGrid(xs=(0.25, 0.30, 0.35, 0.40, 0.45, 0.50), ys=(-0.05, 0.0, 0.05),
                      loads_kg=(0.3, 0.6))
