"""Engine throughput of issue 9 on the 1,430 evaluation rollouts, 2 workers, three interleaved
rounds (best of three): numpy pre-mixing (today), in-Diagram mixing, the load estimator.

    .venv/bin/python docs/online/measure_throughput.py > docs/online/throughput.json
"""
import time, json, numpy as np
from dmp_drake.arm import load_model
from dmp_drake.evaluation import EVAL_LOADS_KG, evaluate, evaluation_grid
from dmp_drake.online import evaluate_unknown_load
from dmp_drake.weights import load_weights
arm = load_model("planar2"); w = load_weights(None, arm)
grid = evaluation_grid(w, 0.010, EVAL_LOADS_KG)
t = {"today": [], "mixing": [], "estimator": []}
for _ in range(3):
    a = time.perf_counter(); evaluate(w, grid, arm, workers=2); t["today"].append(time.perf_counter() - a)
    a = time.perf_counter(); evaluate_unknown_load(arm, w, grid.goals_m, grid.loads_kg, unknown_load=False, workers=2); t["mixing"].append(time.perf_counter() - a)
    a = time.perf_counter(); evaluate_unknown_load(arm, w, grid.goals_m, grid.loads_kg, workers=2); t["estimator"].append(time.perf_counter() - a)
best = {k: min(v) for k, v in t.items()}
print(json.dumps(dict(seconds=t, best=best, mixing_ratio=best["mixing"]/best["today"], estimator_ratio=best["estimator"]/best["today"])))
