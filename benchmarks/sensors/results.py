"""docs/sensors/<model>.json (written by measure.py), read for table.py, figure.py and
known_vs_hidden_fine.py."""
import argparse
import json
from pathlib import Path

HERE = Path(__file__).resolve().parents[2] / "docs" / "sensors"


def result(model: str) -> dict:
    """The result of ``model``: docs/sensors/<model>.json."""
    return json.loads((HERE / f"{model}.json").read_text())


def load(description: str, settings: list[str]):
    """(args, the result, its rows by (sensor, case), the ``settings`` it has) for the
    ``--model`` on the command line."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--model", default="planar2")
    a = p.parse_args()
    d = result(a.model)
    rows = {(r["sensor"], r["case"]): r for r in d["rows"]}
    return a, d, rows, [s for s in settings if any(k[0] == s for k in rows)]
