"""A full disk: every file that cannot be written leaves the previous complete file or folder as
it was, the run stops with one clear line, and a training resumes from its last good checkpoint
bit-identically.

The disk fills in two ways: in this process, the files of the atomic writer run out of space
(ENOSPC after the bytes that still fit, as a real disk does); and for real, on a 4 MB tmpfs in
a mount namespace of its own (``unshare -rm``), where the CLI runs unchanged."""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dmp_drake.errors import DmpDrakeError, OutputError, WriteError
from dmp_drake.io import files
from dmp_drake.io.files import atomic_write, atomic_write_all, load_tree, save_tree

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
#: 1 f1 trial x 2 updates, then 36 f2 nodes x 3 updates; a checkpoint after every update.
TINY = ["train", "--f1-trials", "1", "--f1-updates", "2", "--f2-updates", "3", "--seed", "3",
        "--checkpoint-every", "0"]
STEM = "fast-custom_grid"


class FillingDisk:
    """Files opened by the atomic writer below ``root`` share ``free`` bytes (None: no limit);
    a write past them writes what fits and fails with ENOSPC. ``fill_at(word, n)``: the disk
    fills up as the ``n``-th such file whose name holds ``word`` is opened (``before`` then
    holds the bytes of the file it was to replace)."""

    def __init__(self, root: Path):
        self.root, self.free, self.opened = Path(root), None, {}
        self._trigger, self.before = None, None

    def fill_at(self, word: str, n: int = 1) -> None:
        self._trigger = (word, n)

    def fdopen(self, real):
        def fdopen(fd, *args, **kwargs):
            f = real(fd, *args, **kwargs)
            name = os.readlink(f"/proc/self/fd/{fd}")
            if not name.startswith(str(self.root)):
                return f
            self._count(Path(name))
            return _Filling(f, self)
        return fdopen

    def _count(self, temp: Path) -> None:
        target = temp.parent / temp.name[1:].rsplit(".", 2)[0]  # .NAME.xxxx.tmp -> NAME
        if self._trigger and self._trigger[0] in target.name:
            self.opened[self._trigger[0]] = self.opened.get(self._trigger[0], 0) + 1
            if self.opened[self._trigger[0]] == self._trigger[1]:
                self.free = 0
                self.before = target.read_bytes() if target.exists() else None


class _Filling:
    def __init__(self, f, disk: FillingDisk):
        self._f, self._disk = f, disk

    def write(self, data) -> int:
        n = memoryview(data).nbytes
        free = self._disk.free
        if free is not None and n > free:
            self._f.write(memoryview(data).cast("B")[:free])
            self._f.flush()
            self._disk.free = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        if free is not None:
            self._disk.free -= n
        return self._f.write(data)

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._f.close()


@pytest.fixture
def disk(tmp_path, monkeypatch):
    d = FillingDisk(tmp_path)
    monkeypatch.setattr(files.os, "fdopen", d.fdopen(os.fdopen))
    return d


def no_temp_files(folder: Path) -> bool:
    return not [p for p in folder.rglob(".*") if p.name.endswith(".tmp") or ".tmp-" in p.name]


# -- the writer (unit tier) -----------------------------------------------------------------
def test_a_full_disk_leaves_the_previous_file_and_no_temp_file(tmp_path, disk):
    path = tmp_path / "x.npz"
    atomic_write(path, lambda f: np.savez(f, a=np.arange(10.0)))
    old = path.read_bytes()
    disk.free = 100  # the new file's first 100 bytes fit
    with pytest.raises(WriteError) as e:
        atomic_write(path, lambda f: np.savez(f, a=np.arange(1000.0)))
    assert path.read_bytes() == old and no_temp_files(tmp_path)
    assert str(e.value) == (f"cannot write {path}: No space left on device (its previous version "
                            "is unchanged)")
    assert e.value.errno == errno.ENOSPC and isinstance(e.value, (OutputError, DmpDrakeError))
    with pytest.raises(WriteError, match="nothing was written"):
        atomic_write(tmp_path / "new.json", lambda f: f.write(b"{}"))
    assert not (tmp_path / "new.json").exists()


def test_several_files_are_written_all_or_none(tmp_path, disk):
    a, b = tmp_path / "w.npz", tmp_path / "w.json"
    atomic_write_all({a: lambda f: f.write(b"old arrays"), b: lambda f: f.write(b"old meta")})
    disk.free = len(b"new arrays") + 3  # the first file fits, the second does not
    with pytest.raises(WriteError, match=f"cannot write {b}"):
        atomic_write_all({a: lambda f: f.write(b"new arrays"),
                          b: lambda f: f.write(b"new metadata")})
    assert a.read_bytes() == b"old arrays" and b.read_bytes() == b"old meta"
    assert no_temp_files(tmp_path)


def test_a_checkpoint_that_cannot_be_written_leaves_the_last_one(tmp_path, disk):
    path = tmp_path / "c.npz"
    save_tree(path, dict(update=3, theta=np.ones(5)))
    disk.free = 0
    with pytest.raises(WriteError):
        save_tree(path, dict(update=4, theta=np.zeros(5)))
    back = load_tree(path)
    assert back["update"] == 3 and np.array_equal(back["theta"], np.ones(5))


# -- training and reproduce (slow tier) -------------------------------------------------------
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference") / "w"
    p = subprocess.run([sys.executable, "-m", "dmp_drake", *TINY, "--workers", "2", "--out",
                        str(out)], capture_output=True, text=True, timeout=600, env=ENV)
    assert p.returncode == 0, p.stderr
    return out


def assert_same_training(a: Path, b: Path) -> None:
    for name in (f"{STEM}.npz", f"{STEM}_curves.npz"):
        x, y = np.load(a / name), np.load(b / name)
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k], err_msg=f"{name}: {k}")


def trainer(out: Path):
    from dmp_drake.arm.loading import load_model
    from dmp_drake.cli.train import protocol_from_args
    from dmp_drake.cli import build_parser
    from dmp_drake.learning.training import Trainer
    args = build_parser().parse_args(TINY)
    return Trainer(protocol_from_args(args), out, arm=load_model("planar2"), seed=3, workers=1,
                   checkpoint_every_s=0)


@pytest.mark.slow
def test_training_stops_on_a_full_disk_and_resumes_from_the_last_checkpoint(tmp_path, disk,
                                                                           reference):
    out = tmp_path / "w"
    disk.fill_at("checkpoint", 5)  # f1's 2 updates and its end, f2's update 1; then full
    with pytest.raises(WriteError) as e:
        trainer(out).train()
    assert str(e.value).startswith(f"training stopped: cannot write {out / STEM}.checkpoint.npz:"
                                   " No space left on device (its previous version is unchanged)")
    assert str(e.value).endswith("the checkpoint keeps the last update written before: free "
                                 "space, then rerun with --resume")
    ckpt = out / f"{STEM}.checkpoint.npz"
    assert disk.before is not None and ckpt.read_bytes() == disk.before  # untouched
    state = load_tree(ckpt)
    assert (state["phase"], state["update"]) == ("f2", 1)
    assert no_temp_files(tmp_path) and not (out / f"{STEM}.npz").exists()
    disk.free, disk._trigger = None, None  # space again
    trainer(out).train(resume=True)
    assert_same_training(reference, out)
    assert not ckpt.exists()


@pytest.mark.slow
def test_weights_that_cannot_be_written_keep_the_checkpoint(tmp_path, disk, reference):
    out = tmp_path / "w"
    disk.fill_at(f"{STEM}.json")  # the arrays' temp file is written, the metadata's is not
    with pytest.raises(WriteError) as e:
        trainer(out).train()
    assert "training finished but its results cannot be written: cannot write" in str(e.value)
    assert str(e.value).endswith(f"the checkpoint {out / STEM}.checkpoint.npz is kept: free "
                                 "space, then rerun with --resume")
    assert not (out / f"{STEM}.npz").exists() and not (out / f"{STEM}.json").exists()
    assert load_tree(out / f"{STEM}.checkpoint.npz")["update"] == 3  # the last f2 update
    disk.free, disk._trigger = None, None
    trainer(out).train(resume=True)
    assert_same_training(reference, out)


@pytest.mark.slow
def test_reproduce_on_a_full_disk_keeps_the_previous_set(tmp_path, disk, capsys):
    from dmp_drake.cli import main
    res = tmp_path / "res"
    args = ["reproduce", "--out", str(res), "--verify", "0", "--step-mm", "50", "--workers", "1"]
    assert main([*args, "--loads", "0.3", "0.6"]) == 0
    before = {p.name: p.read_bytes() for p in res.iterdir()}
    capsys.readouterr()
    disk.fill_at("summary.json")  # rollouts.csv is written, the summary is not
    assert main([*args, "--loads", "0.3", "0.45"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"dmp-drake: error: cannot write the results into {res}: No space left "
                       f"on device; {res} keeps its previous complete set")
    assert len([x for x in err if x.startswith("dmp-drake")]) == 1
    assert {p.name: p.read_bytes() for p in res.iterdir()} == before
    assert not list(tmp_path.glob(".res.tmp-*"))


# -- a real full disk -------------------------------------------------------------------------
def _namespaces_work() -> str | None:
    try:
        p = subprocess.run(["unshare", "-rm", "true"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as e:
        return str(e)
    return None if p.returncode == 0 else p.stderr.strip()


@pytest.mark.slow
def test_a_real_full_tmpfs_stops_reproduce_and_train_and_nothing_is_lost(tmp_path):
    why = _namespaces_work()
    if why:
        pytest.skip(f"no mount namespace for a tmpfs here: {why}")
    disk, out = tmp_path / "disk", tmp_path / "out"
    disk.mkdir()
    out.mkdir()
    train = TINY[:6] + ["8"] + TINY[7:] + ["--workers", "2"]  # 8 f2 updates: time to fill
    p = subprocess.run(["unshare", "-rm", sys.executable, str(Path(__file__).with_name(
        "full_disk_driver.py")), str(disk), str(out), json.dumps(train)],
        capture_output=True, text=True, timeout=1800, env=ENV)
    assert p.returncode == 0, p.stderr
    r = json.loads((out / "report.json").read_text())
    assert r["first"]["rc"] == 0 and r["free_before_second_bytes"] <= 40 * 1024
    # reproduce: one line, the previous set byte for byte, nothing left beside it
    assert r["second"]["rc"] == 2 and not r["second"]["traceback"], r["second"]["stderr_tail"]
    assert r["second"]["errors"] == [f"dmp-drake: error: cannot write the results into "
                                     f"{disk / 'res'}: No space left on device; {disk / 'res'} "
                                     "keeps its previous complete set"]
    for f in (out / "before").iterdir():
        assert (out / "after" / f.name).read_bytes() == f.read_bytes(), f.name
    assert sorted(p.name for p in (out / "after").iterdir()) == sorted(
        p.name for p in (out / "before").iterdir())
    assert r["left_beside"] == ["filler", "res"]  # no temporary folder, no lock
    # train: one line, a complete checkpoint at or after the fill, then bit-identical
    assert r["train"]["rc"] == 2 and not r["train"]["traceback"], r["train"]["stderr_tail"]
    assert len(r["train"]["errors"]) == 1 and "No space left on device" in r["train"]["errors"][0]
    assert 1 <= r["f2_update_at_fill"] <= r["f2_update_after_failure"] < 8
    assert load_tree(out / "checkpoint_after_failure.npz")["phase"] == "f2"
    assert r["resume"]["rc"] == 0, r["resume"]
    ref8 = tmp_path / "ref8"
    q = subprocess.run([sys.executable, "-m", "dmp_drake", *train, "--out", str(ref8)],
                       capture_output=True, text=True, timeout=600, env=ENV)
    assert q.returncode == 0, q.stderr
    assert_same_training(ref8, out / "w")
