"""docs/sensors/<model>.json (written by measure.py), read for table.py and figure.py, with the
rows of docs/sensors/<model>_exact.json (the exact-state --adapt rows and pushes, measured again
after the identifier changed; each file keeps its own provenance) in place of the same rows."""
import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parents[2] / "docs" / "sensors"


def load(description: str, settings: list[str]):
    """(args, the result, its rows by (sensor, case), the ``settings`` it has) for the
    ``--model`` on the command line."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--model", default="planar2")
    a = p.parse_args()
    d = json.loads((HERE / f"{a.model}.json").read_text())
    newer = HERE / f"{a.model}_exact.json"
    if newer.exists():
        e = json.loads(newer.read_text())
        if e["rollouts"] != d["rollouts"]:
            raise SystemExit(f"{newer} holds another grid ({e['rollouts']} rollouts)")
        again = {(r["sensor"], r["case"]) for r in e["rows"]}
        pushed = {(r["sensor"], r["k_scale"], r["adapt"], r["unknown_load"]) for r in e["push"]}
        d = dict(d, rows=[r for r in d["rows"] if (r["sensor"], r["case"]) not in again]
                 + e["rows"],
                 push=[r for r in d.get("push", []) if (r["sensor"], r["k_scale"], r["adapt"],
                                                        r["unknown_load"]) not in pushed]
                 + e["push"])
    rows = {(r["sensor"], r["case"]): r for r in d["rows"]}
    return a, d, rows, [s for s in settings if any(k[0] == s for k in rows)]
