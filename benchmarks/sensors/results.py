"""docs/sensors/<model>.json (written by measure.py), read for table.py, figure.py and
known_vs_hidden_fine.py, with the rows of docs/sensors/<model>_exact.json (the exact-state
--adapt rows and pushes, measured again after the identifier changed; each file keeps its own
provenance) in place of the same rows."""
import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parents[2] / "docs" / "sensors"


def result(model: str) -> dict:
    """The result of ``model``: <model>.json with <model>_exact.json's rows and pushes in place
    of the same ones."""
    d = json.loads((HERE / f"{model}.json").read_text())
    newer = HERE / f"{model}_exact.json"
    if not newer.exists():
        return d
    e = json.loads(newer.read_text())
    if e["rollouts"] != d["rollouts"]:
        raise SystemExit(f"{newer} holds another grid ({e['rollouts']} rollouts)")

    def push_key(r):
        return r["sensor"], r["k_scale"], r["adapt"], r["unknown_load"]
    again = {(r["sensor"], r["case"]) for r in e["rows"]}
    pushed = {push_key(r) for r in e["push"]}
    return dict(d, rows=[r for r in d["rows"] if (r["sensor"], r["case"]) not in again]
                + e["rows"],
                push=[r for r in d.get("push", []) if push_key(r) not in pushed] + e["push"])


def load(description: str, settings: list[str]):
    """(args, the result, its rows by (sensor, case), the ``settings`` it has) for the
    ``--model`` on the command line."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--model", default="planar2")
    a = p.parse_args()
    d = result(a.model)
    rows = {(r["sensor"], r["case"]): r for r in d["rows"]}
    return a, d, rows, [s for s in settings if any(k[0] == s for k in rows)]
