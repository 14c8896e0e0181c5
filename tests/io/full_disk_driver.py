"""Run inside ``unshare -rm`` (a mount namespace of its own): mounts a small tmpfs on DISK, runs
`reproduce` and `train` on it until the disk is full, and copies what is left to OUT.

    python full_disk_driver.py DISK OUT REFERENCE_TRAIN_ARGS_JSON

OUT/report.json holds each step's exit status and error lines; OUT/ a copy of the results
folder before and after the failed run and the resumed training's weights. Used by
tests/io/test_full_disk.py, which asserts on them.
"""

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

DISK, OUT = Path(sys.argv[1]), Path(sys.argv[2])
TRAIN = json.loads(sys.argv[3])
REPRODUCE = ["reproduce", "--verify", "0", "--step-mm", "50", "--workers", "1"]


def dmp(*args, wait=True):
    argv = [sys.executable, "-m", "dmp_drake", *args]
    if not wait:
        return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return subprocess.run(argv, capture_output=True, text=True, timeout=900)


def step(p):
    return dict(rc=p.returncode, errors=[x for x in p.stderr.splitlines()
                                         if x.startswith("dmp-drake")],
                traceback="Traceback" in p.stderr,
                stderr_tail=p.stderr[-4000:])


def f2_update(path) -> int:
    from dmp_drake.io.files import NpzError, load_tree
    try:
        state = load_tree(path)
    except (NpzError, FileNotFoundError):
        return -1
    return state["update"] if state["phase"] == "f2" else -1


def fill(leave_bytes: int) -> None:
    """Fill DISK until at most ``leave_bytes`` are free (tmpfs counts whole pages)."""
    filler = DISK / "filler"
    with open(filler, "ab") as f:
        while shutil.disk_usage(DISK).free > leave_bytes:
            try:
                f.write(b"\0" * max(4096, min(2**20, shutil.disk_usage(DISK).free - leave_bytes)))
                f.flush()
            except OSError:
                break


def main() -> None:
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "full-disk-test", str(DISK)],
                   check=True)
    report = {}
    res = DISK / "res"
    report["first"] = step(dmp(*REPRODUCE, "--loads", "0.3", "0.6", "--out", str(res)))
    shutil.copytree(res, OUT / "before")
    fill(leave_bytes=40 * 1024)  # the CSV and the JSON fit, the figures do not
    report["free_before_second_bytes"] = shutil.disk_usage(DISK).free
    report["second"] = step(dmp(*REPRODUCE, "--loads", "0.3", "0.45", "--out", str(res)))
    shutil.copytree(res, OUT / "after")
    report["left_beside"] = sorted(p.name for p in DISK.iterdir())
    (DISK / "filler").unlink()

    w = DISK / "w"
    run = dmp(*TRAIN, "--out", str(w), wait=False)
    ckpt = w / "fast-custom_grid.checkpoint.npz"
    t0 = time.monotonic()
    while f2_update(ckpt) < 1 and run.poll() is None and time.monotonic() - t0 < 600:
        time.sleep(0.05)
    report["f2_update_at_fill"] = f2_update(ckpt)
    fill(leave_bytes=0)
    _, stderr = run.communicate(timeout=600)
    report["train"] = step(subprocess.CompletedProcess(run.args, run.returncode, "", stderr))
    report["left_in_w"] = sorted(p.name for p in w.iterdir())
    report["f2_update_after_failure"] = f2_update(ckpt)
    shutil.copy(ckpt, OUT / "checkpoint_after_failure.npz")
    (DISK / "filler").unlink()
    report["resume"] = step(dmp(*TRAIN, "--out", str(w), "--resume"))
    shutil.copytree(w, OUT / "w")
    (OUT / "report.json").write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
