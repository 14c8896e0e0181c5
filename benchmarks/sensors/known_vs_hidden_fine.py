"""--adapt, load known against hidden, on a finer engine -> docs/sensors/known_vs_hidden_fine.json.

The (sensor, mismatch) cells of docs/sensors/planar2.json where the
known-load case ended worse at T + 1 s than the hidden-load one: each case's 1,430 rollouts on
the engine's default (10 / 20 ms Richardson pair, as measured there), then the worst WORST of
each case (by hold error, their union) again at a 1.25 ms plant step without extrapolation,
and -- with the exact state; the encoder model needs a discrete plant -- on the continuous
plant and controller (RK3, accuracy 1e-6), the same encoder seeds.

    python benchmarks/sensors/known_vs_hidden_fine.py [WORST] [all]

``all``: every (sensor, mismatch) cell of docs/sensors/planar2.json, not only those
(-> docs/sensors/known_vs_hidden_exact.json).
"""
import dataclasses
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
from measure import SENSORS, run, grid_of  # noqa: E402
import measure  # noqa: E402
import results  # noqa: E402
from dmp_drake.arm.loading import load_model  # noqa: E402
from dmp_drake.io.files import atomic_write_text, dumps_strict  # noqa: E402
from dmp_drake.io.provenance import provenance  # noqa: E402
from dmp_drake.learning.weights import load_weights  # noqa: E402
from dmp_drake.sim.banks import build_online_bank  # noqa: E402
from dmp_drake.sim.engine import Batch, RolloutEngine  # noqa: E402
from dmp_drake.studies.checks import seeds  # noqa: E402
from dmp_drake.studies.online import online_options  # noqa: E402
arm = load_model("planar2"); w = load_weights(None, arm)
G, L = grid_of(arm, w, False)


def worse_cells() -> list:
    """(sensor, k scale, c scale) of the cells where the load known ended worse at T + 1 s (the
    results as table.py reads them)."""
    rows = {(r["sensor"], r["case"]): r for r in results.result("planar2")["rows"]}
    return [(s, rows[(s, c)]["k_scale"], rows[(s, c)]["c_scale"]) for s, c in rows
            if c.endswith("load known") and (s, c[:-5] + "hidden") in rows
            and rows[(s, c)]["max_hold_error_m"] > rows[(s, c[:-5] + "hidden")]["max_hold_error_m"]]


CELLS = worse_cells()
WORST = int(sys.argv[1]) if len(sys.argv) > 1 else 30
ALL = sys.argv[2:] == ["all"]
if ALL:
    CELLS = [(sensor, k, c) for sensor in SENSORS
             for k, c in ((0.9, 1.0), (1.1, 1.0), (1.0, 0.8), (1.0, 1.2))]
H = 0.00125
def case_name(unknown, k, c):
    for name, v in measure.CASES.items():
        if v == (unknown, True, k, c):
            return name
    raise KeyError((unknown, k, c))
rows = []
for sensor, k, c in CELLS:
    t0 = time.time()
    outs = {h: run(arm, w, G, L, sensor, case_name(h == "hidden", k, c), 2)
            for h in ("known", "hidden")}
    idx = np.array(sorted(set(np.argsort(-outs["known"].hold_error_m)[:WORST])
                          | set(np.argsort(-outs["hidden"].hold_error_m)[:WORST])))
    bits, noise, gear_noise = SENSORS[sensor]
    fine, exact = {}, {}
    for h in ("known", "hidden"):
        opts = online_options(w, unknown_load=h == "hidden", adapt=True, encoder_bits=bits,
                              encoder_noise_rad=noise)
        opts = dataclasses.replace(opts, encoder=dataclasses.replace(
            opts.encoder, gear_noise_rad=gear_noise))
        e = RolloutEngine(arm=arm, config=w.config, time_step=H, hold_s=1.0, online=opts,
                          plant=arm.with_plant_scales(k, c), richardson=False)
        b = Batch(G[idx], L[idx], w.f1, np.zeros((len(idx),) + w.f2.shape[1:]),
                  seeds=seeds(0, len(G))[idx])
        fine[h] = e.run(b)
        if opts.encoder.bits is not None or noise or gear_noise:
            continue  # the encoder model needs a discrete plant
        bank = build_online_bank(arm, len(idx), opts, config=w.config, time_step=None,
                                 plant_arm=arm.with_plant_scales(k, c))
        bank.set_accuracy(1e-6, "runge_kutta3")
        T = w.config.duration_s
        log = bank.run(goals_m=G[idx], loads_kg=L[idx], duration_s=T + 1.0,
                       f1_weights=np.broadcast_to(w.f1, (len(idx),) + w.f1.shape),
                       seeds=seeds(0, len(G))[idx])
        exact[h] = {name: np.linalg.norm(arm.forward_kinematics(log.drive_at(at)) - G[idx],
                                         axis=1) for name, at in (("T", T), ("hold", T + 1.0))}
    row = dict(sensor=sensor, k_scale=k, c_scale=c, rollouts=len(G), rechecked=int(len(idx)),
               engine_max_hold_error_m={h: float(outs[h].hold_error_m.max()) for h in outs},
               engine_max_hold_error_m_on_rechecked={
                   h: float(outs[h].hold_error_m[idx].max()) for h in outs},
               fine_max_hold_error_m={h: float(fine[h].hold_error_m.max()) for h in fine},
               fine_max_error_m={h: float(fine[h].error_m.max()) for h in fine},
               exact_max_hold_error_m={h: float(exact[h]["hold"].max()) for h in exact} or None,
               exact_max_error_m={h: float(exact[h]["T"].max()) for h in exact} or None,
               seconds=round(time.time() - t0, 1))
    rows.append(row)
    print(json.dumps(row), flush=True)
doc = dict(what=__doc__, plant_step_s=H, worst_per_case=WORST, rows=rows, provenance=provenance())
name = "known_vs_hidden_exact.json" if ALL else "known_vs_hidden_fine.json"
out = Path(__file__).resolve().parents[2] / "docs" / "sensors" / name
atomic_write_text(out, dumps_strict(doc, indent=1) + "\n")
