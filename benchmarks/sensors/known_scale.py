"""--adapt with the load known against hidden, on the continuous plant: what the identified
plant's common scale does -> docs/sensors/known_scale.json.

With the load hidden only k / m and c / m are identifiable; the identifier's spring prior picks
the scale (k near the model's), so on a plant with k x s the hidden case identifies
(m, k, c) x ~1/s. With the load known the identifier's m is pinned at the load (scale 1). Here
the load-known case runs with the identifier's m pinned at LAMBDA x the load instead (nothing
else changed: the mixing still takes the true load), so the scale's own effect on the held
error shows, without the engine's discretisation: a continuous plant and controller (RK3,
accuracy 1e-6; the same rollouts at 1e-8 move by < 1e-6 mm), exact state, every STRIDE-th of
planar2's 1,430 evaluation rollouts.

    python benchmarks/sensors/known_scale.py [--k 0.9] [--c 1] [--stride 11]
        [--lambdas 0.9 1 1.11 1.25]
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from measure import grid_of  # noqa: E402
import dmp_drake.controller as controller  # noqa: E402
from dmp_drake.arm.loading import load_model  # noqa: E402
from dmp_drake.io.files import atomic_write_text, dumps_strict  # noqa: E402
from dmp_drake.io.provenance import provenance  # noqa: E402
from dmp_drake.learning.weights import load_weights  # noqa: E402
from dmp_drake.online.options import KNOWN_LOAD_VARIANCE_KG2  # noqa: E402
from dmp_drake.sim.banks import build_online_bank  # noqa: E402
from dmp_drake.studies.online import online_options  # noqa: E402

ACCURACY, BANK = 1e-6, 13
_set_load = controller.DmpController.set_load


def pinned_at(scale: float):
    """DmpController.set_load, with the identifier's m then pinned at ``scale`` x the load."""
    def set_load(self, context, load_kg):
        _set_load(self, context, load_kg)
        loads = np.broadcast_to(np.asarray(load_kg, dtype=float), (self.n_arms,))
        self.identifier.set_prior(self._sub(self.identifier, context), scale * loads,
                                  np.full(self.n_arms, KNOWN_LOAD_VARIANCE_KG2))
    return set_load


def run(arm, w, plant, G, L, hidden: bool) -> dict:
    T = w.config.duration_s
    opts = online_options(w, unknown_load=hidden, adapt=True)
    hold, final = [], []
    bank = build_online_bank(arm, BANK, opts, config=w.config, time_step=None, plant_arm=plant)
    bank.set_accuracy(ACCURACY, "runge_kutta3")
    for a in range(0, len(G), BANK):
        g, m = G[a:a + BANK], L[a:a + BANK]
        pad = BANK - len(g)
        g, m = np.concatenate([g, np.repeat(g[-1:], pad, 0)]), np.concatenate([m, [m[-1]] * pad])
        log = bank.run(goals_m=g, loads_kg=m, duration_s=T + 1.0,
                       f1_weights=np.broadcast_to(w.f1, (BANK,) + w.f1.shape))
        keep = slice(0, BANK - pad)
        for at, out in ((T, final), (T + 1.0, hold)):
            out.extend(np.linalg.norm(arm.forward_kinematics(log.drive_at(at)) - g,
                                      axis=1)[keep])
    return dict(max_error_m=float(np.max(final)), max_hold_error_m=float(np.max(hold)),
                median_hold_error_m=float(np.median(hold)), hold_error_m=hold)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--k", type=float, default=0.9)
    p.add_argument("--c", type=float, default=1.0)
    p.add_argument("--stride", type=int, default=11)
    p.add_argument("--lambdas", type=float, nargs="+", default=[0.9, 1.0, 1.11, 1.25])
    a = p.parse_args()
    arm = load_model("planar2")
    w = load_weights(None, arm)
    G, L = grid_of(arm, w, False)
    G, L = G[::a.stride], L[::a.stride]
    plant = arm.with_plant_scales(a.k, a.c)
    rows = []
    t0 = time.time()
    hidden = run(arm, w, plant, G, L, True)
    rows.append(dict(case="hidden", **{k: v for k, v in hidden.items() if k != "hold_error_m"}))
    print(json.dumps(rows[-1]), flush=True)
    for lam in a.lambdas:
        controller.DmpController.set_load = pinned_at(lam)
        try:
            known = run(arm, w, plant, G, L, False)
        finally:
            controller.DmpController.set_load = _set_load
        worse = np.array(known["hold_error_m"]) > np.array(hidden["hold_error_m"])
        rows.append(dict(case="known", identifier_m_over_load=lam,
                         **{k: v for k, v in known.items() if k != "hold_error_m"},
                         fraction_worse_than_hidden=float(worse.mean())))
        print(json.dumps(rows[-1]), flush=True)
    doc = dict(what=__doc__, k_scale=a.k, c_scale=a.c, rollouts=len(G), stride=a.stride,
               accuracy=ACCURACY, integrator="runge_kutta3", rows=rows,
               seconds=round(time.time() - t0, 1), provenance=provenance())
    out = Path(__file__).resolve().parents[2] / "docs" / "sensors" / "known_scale.json"
    atomic_write_text(out, dumps_strict(doc, indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
