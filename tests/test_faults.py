"""Faults a long run meets, as a user meets them: a full disk, a quota, the file size limit, a
read-only file system or no permission while a file is written (checkpoints, steps.csv,
train.log, TensorBoard, summary.json, reports, predictions, exports, the weight registry), a
second command on a folder that a live one writes, and a fault inside a data-loading worker
or a training step.

Each must end with one ``... error: ...`` line naming the file and the cause, the status of
:mod:`gwcnet.cli` (1 once the work runs, 2 for a folder in use), no traceback, the last good
checkpoint and earlier outputs as they were, and no temporary file left.

The errors come from the kernel where this machine lets a test make them (``RLIMIT_FSIZE``
for EFBIG; a small tmpfs for ENOSPC and a read-only bind mount for EROFS, in a user and
mount namespace of ``unshare -rm``), and otherwise from a writer patched to fail
(:func:`failing_writes`: every ``open()`` of a matching file name, by Python code, logging or
TensorBoard, gives a file whose ``write()`` raises that OSError).  Commands run in this
process (``cli.main``) or, for limits, mounts and concurrent runs, as ``python -m gwcnet``.
The network is the tiny one of tests/test_train.py on 32x64 crops, one torch thread.
"""

from __future__ import annotations

import builtins
import errno
import hashlib
import importlib.util
import io
import json
import os
import re
import resource
import shutil
import signal
import socket
import subprocess
import sys
import time
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest
import torch

import gwcnet
from cli_helpers import ENV, REPO, Result, assert_error, start
from gwcnet import cli, read_checkpoint
from gwcnet.data import io as gio
from gwcnet.errors import CommandError, Interrupted
from gwcnet.lock import LOCK_NAME, FolderLock
from gwcnet.training import LATEST
from gwcnet.training.distributed import Runtime
from gwcnet.training.run import run_lock
from gwcnet.training.step import TrainStep

TINY = ["--crop", "32x64", "--maxdisp", "16", "--model", "gwcnet-g", "--base-channels", "2",
        "--impl", "reference", "--no-progress", "--device", "cpu", "--batch-size", "2",
        "--synthetic-size", "50", "--no-val", "--save-every", "1"]
QUIET = [*TINY, "--no-tensorboard"]
# One torch thread per process: a 2-core machine running tests side by side slows a step
# tenfold when each process spins two.
SUBPROCESS_ENV = {**ENV, "OMP_NUM_THREADS": "1"}
CAUSE = {e: os.strerror(e) for e in (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES)}


# ------------------------------------------------------------------------------- helpers

@pytest.fixture(autouse=True, scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class _FailingFile:
    """A file whose ``write()`` raises ``OSError(err)`` once ``room`` bytes (or characters)
    are written, after writing what fits, as a full disk does."""

    def __init__(self, file, err: int, room: int):
        self._file, self._err, self._room = file, err, room

    def write(self, data):
        if len(data) > self._room:
            if self._room:
                self._file.write(data[:self._room])
                self._room = 0
            raise OSError(self._err, os.strerror(self._err))
        self._room -= len(data)
        return self._file.write(data)

    def __getattr__(self, name):
        return getattr(self._file, name)

    def __iter__(self):
        return iter(self._file)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()


def failing_writes(monkeypatch, pattern: str, err: int, room: int = 0) -> list:
    """From now on, files whose name matches the glob ``pattern``, opened for writing by
    ``open()`` / ``io.open()`` (Python code, logging, TensorBoard), fail their writes with
    ``err`` after ``room`` bytes.  Returns the list of paths so opened."""
    real_open = builtins.open
    opened = []

    def fake_open(file, mode="r", *args, **kwargs):
        f = real_open(file, mode, *args, **kwargs)
        if (isinstance(file, (str, bytes, os.PathLike)) and set(mode) & set("wax+")
                and fnmatch(Path(os.fsdecode(file)).name, pattern)):
            opened.append(Path(os.fsdecode(file)))
            return _FailingFile(f, err, room)
        return f

    # logging's file handler and zipfile look open() up when they open a file: patched too.
    monkeypatch.setattr(builtins, "open", fake_open)
    monkeypatch.setattr(io, "open", fake_open)  # TensorBoard's gfile
    return opened


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def leftovers(folder: Path) -> list[Path]:
    """Temporary files and locks left in ``folder`` (and below)."""
    return [p for p in folder.rglob(".*") if p.name.endswith(".tmp") or ".tmp." in p.name
            or p.name == LOCK_NAME]


def run_cli(capsys, *argv) -> Result:
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return Result([str(a) for a in argv], code, out, err)


@pytest.fixture(scope="module")
def base_run(tmp_path_factory) -> Path:
    """A tiny run stopped at step 2 (a checkpoint after each step, summary.json)."""
    logdir = tmp_path_factory.mktemp("faults") / "base"
    assert cli.main(["train", "--logdir", str(logdir), *QUIET, "--max-steps", "2"]) == 0
    return logdir


@pytest.fixture
def run_copy(base_run, tmp_path) -> Path:
    """A copy of the base run to resume (and damage)."""
    return Path(shutil.copytree(base_run, tmp_path / "run"))


def assert_state_kept(logdir: Path, latest_sha: str, step: int) -> None:
    """The checkpoint of ``step`` is on disk, byte for byte, and nothing was left behind."""
    assert sha(logdir / LATEST) == latest_sha
    assert read_checkpoint(logdir / LATEST).step == step
    assert leftovers(logdir) == []


def _namespaces_work() -> bool:
    try:
        return subprocess.run(["unshare", "-rm", "true"], capture_output=True,
                              timeout=30).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


needs_namespaces = pytest.mark.skipif(
    not _namespaces_work(), reason="needs `unshare -rm` (user and mount namespaces) to mount "
                                   "a small tmpfs or a read-only bind; as root, chmod does not "
                                   "stop writes, so there is no other way to get the real error")


def in_namespace(script: str, **variables) -> subprocess.CompletedProcess:
    """``sh -c script`` as root of new user and mount namespaces (its mounts vanish with
    it), with ``variables`` and the tests' environment."""
    env = {**SUBPROCESS_ENV, "PY": sys.executable, **{k: str(v) for k, v in variables.items()}}
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=600)


# ------------------------------------------------------------------ training: write faults

@pytest.mark.parametrize("err", sorted(CAUSE), ids=lambda e: errno.errorcode[e])
def test_a_checkpoint_that_cannot_be_written_stops_with_one_line(err, run_copy, monkeypatch,
                                                                 capsys):
    """The checkpoint of step 3 fails (ENOSPC, EDQUOT, EROFS, EACCES): status 1, one line
    naming the file and the cause, the checkpoint of step 2 unchanged, no temporary."""
    before = sha(run_copy / LATEST)
    failing_writes(monkeypatch, f".{LATEST}.*.tmp", err, room=4096)
    result = run_cli(capsys, "train", "--logdir", run_copy, *QUIET, "--max-steps", "4",
                     "--resume")
    assert_error(result, 1, f"error: cannot write {run_copy / LATEST}: {CAUSE[err]} (the last "
                            f"good checkpoint, step 2, is intact)")
    assert_state_kept(run_copy, before, 2)
    if err == errno.ENOSPC:
        # The run goes on from there once the disk has room again.
        monkeypatch.undo()
        result = run_cli(capsys, "train", "--logdir", run_copy, *QUIET, "--max-steps", "3",
                         "--resume")
        assert result.code == 0, result.stderr
        assert read_checkpoint(run_copy / LATEST).step == 3


def test_the_first_checkpoint_of_a_new_run(tmp_path, monkeypatch, capsys):
    logdir = tmp_path / "new"
    failing_writes(monkeypatch, f".{LATEST}.*.tmp", errno.ENOSPC)
    result = run_cli(capsys, "train", "--logdir", logdir, *QUIET, "--max-steps", "2")
    assert_error(result, 1, f"cannot write {logdir / LATEST}: No space left on device (no "
                            f"checkpoint had been written)")
    assert not (logdir / LATEST).exists() and leftovers(logdir) == []


@pytest.mark.parametrize("name, pattern, err, step", [
    pytest.param("steps.csv", "steps.csv", errno.EDQUOT, 2, id="steps.csv"),  # a part of a row
    # Written by logging, which printed a traceback and went on without the file.
    pytest.param("train.log", "train.log", errno.EROFS, 2, id="train.log"),
    # After the last step and its checkpoint.
    pytest.param("summary.json", ".summary.json.*.tmp", errno.ENOSPC, 3, id="summary.json"),
])
def test_a_record_that_cannot_be_written_stops_the_run(name, pattern, err, step, run_copy,
                                                       monkeypatch, capsys):
    summary = sha(run_copy / "summary.json")
    failing_writes(monkeypatch, pattern, err, room=64)
    result = run_cli(capsys, "train", "--logdir", run_copy, *QUIET, "--max-steps", "3",
                     "--resume")
    line = assert_error(result, 1, f"cannot write {run_copy / name}: {CAUSE[err]} (the last "
                                   f"good checkpoint, {run_copy / LATEST}, step {step}, is "
                                   f"intact)")
    assert "Logging error" not in result.stderr, line
    assert read_checkpoint(run_copy / LATEST).step == step and leftovers(run_copy) == []
    assert sha(run_copy / "summary.json") == summary
    if name == "steps.csv":
        # A resumed run drops the part of a row, then appends its own.
        monkeypatch.undo()
        assert run_cli(capsys, "train", "--logdir", run_copy, *QUIET, "--max-steps", "3",
                       "--resume").code == 0
        rows = (run_copy / name).read_text().splitlines()
        assert [r.split(",")[0] for r in rows] == ["step", "1", "2", "3"], rows
        assert len({len(r.split(",")) for r in rows}) == 1, rows


def test_tensorboard_failing_in_its_thread_stops_the_run(run_copy, monkeypatch, capsys):
    """TensorBoard writes its event file in a thread of its own: a failure there once
    printed "Exception in thread" with a traceback in the middle of the run."""
    from tensorboard.summary.writer import record_writer

    real_write = record_writer.RecordWriter.write
    calls = []

    def write(self, data):
        calls.append(1)
        if len(calls) > 1:  # after the file's header record
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(self, data)

    monkeypatch.setattr(record_writer.RecordWriter, "write", write)
    result = run_cli(capsys, "train", "--logdir", run_copy, *TINY, "--max-steps", "5",
                     "--resume", "--log-every", "1")
    line = assert_error(result, 1, f"cannot write {run_copy}{os.sep}events.out.tfevents.",
                        ": No space left on device (the last good checkpoint")
    assert "Exception in thread" not in result.stderr, result.stderr
    kept = int(re.search(r"step (\d+), is intact\)$", line)[1])
    assert 2 <= kept < 5 and read_checkpoint(run_copy / LATEST).step == kept
    assert leftovers(run_copy) == []


def test_the_file_size_limit_of_a_real_process(run_copy):
    """``ulimit -f`` below the checkpoint's size: the kernel's EFBIG (SIGXFSZ ignored, as
    Python does), in torch.save's own writes."""
    before = sha(run_copy / LATEST)

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (2 ** 20, 2 ** 20))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    argv = ["train", "--logdir", str(run_copy), *QUIET, "--max-steps", "4", "--resume"]
    proc = subprocess.run([sys.executable, "-m", "gwcnet", *argv], env=SUBPROCESS_ENV,
                          capture_output=True, text=True, timeout=600, preexec_fn=limit)
    assert_error(Result(argv, proc.returncode, proc.stdout, proc.stderr), 1,
                 f"cannot write {run_copy / LATEST}: File too large, beyond the process's file "
                 f"size limit (ulimit -f)", "(the last good checkpoint, step 2, is intact)")
    assert_state_kept(run_copy, before, 2)


@needs_namespaces
def test_a_full_file_system(tmp_path):
    """A 48 MiB tmpfs: the first checkpoint (34 MiB) fits, the second does not (the old one
    stays until the new one is complete): the kernel's ENOSPC."""
    logdir, out = tmp_path / "small", tmp_path / "seen"
    logdir.mkdir()
    out.mkdir()
    argv = " ".join(["train", "--logdir", '"$LOGDIR"', *QUIET, "--max-steps", "3"])
    proc = in_namespace(
        'mount -t tmpfs -o size=48m tmpfs "$LOGDIR" || exit 99\n'
        f'"$PY" -m gwcnet {argv} 2> "$OUT/stderr"\n'
        'echo $? > "$OUT/rc"; ls -A "$LOGDIR" > "$OUT/listing"\n'
        'cp "$LOGDIR/checkpoint_latest.ckpt" "$OUT/latest.ckpt"\n',
        LOGDIR=logdir, OUT=out)
    assert proc.returncode == 0, proc.stderr
    result = Result(["train"], int((out / "rc").read_text()), "", (out / "stderr").read_text())
    assert_error(result, 1, f"cannot write {logdir / LATEST}: No space left on device (the last "
                            f"good checkpoint, step 1, is intact)")
    listing = (out / "listing").read_text().split()
    assert not [n for n in listing if n.endswith(".tmp") or n == LOCK_NAME], listing
    assert read_checkpoint(out / "latest.ckpt").step == 1


# ----------------------------------------------------------- inference and tools: writes

@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> dict:
    """A tiny checkpoint and a 32x64 pair."""
    root = tmp_path_factory.mktemp("tiny")
    torch.manual_seed(0)
    model = gwcnet.build_model("gwcnet-g", maxdisp=16, impl="reference", base_channels=2)
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, size=(32, 68, 3), dtype=np.uint8)
    gio.write_image(root / "l.png", np.ascontiguousarray(texture[:, 4:]))
    gio.write_image(root / "r.png", np.ascontiguousarray(texture[:, :64]))
    ckpt = gwcnet.save_model(model, root / "tiny.ckpt")
    return {"root": root, "ckpt": ckpt, "left": root / "l.png", "right": root / "r.png",
            "model": ["--loadckpt", ckpt, "--impl", "reference", "--device", "cpu"]}


def test_a_prediction_that_cannot_be_written(tiny, tmp_path, monkeypatch, capsys):
    """Once written in place by Pillow: a failed write truncated the earlier output."""
    out = tmp_path / "pred"
    out.mkdir()
    (out / "l_disp.png").write_bytes(b"an earlier prediction")
    failing_writes(monkeypatch, "*l_disp.png*", errno.EROFS, room=100)
    result = run_cli(capsys, "predict", "--left", tiny["left"], "--right", tiny["right"],
                     *tiny["model"], "--out", out)
    assert_error(result, 1, f"cannot write {out / 'l_disp.png'}: Read-only file system")
    assert (out / "l_disp.png").read_bytes() == b"an earlier prediction"
    assert leftovers(out) == []


def test_a_report_that_cannot_be_written_keeps_the_earlier_pair(tiny, tmp_path, monkeypatch,
                                                               capsys):
    """The .md fails: the JSON beside it is not replaced alone (once it was)."""
    out = tmp_path / "eval"
    out.mkdir()
    for suffix in ("json", "md"):
        (out / f"report_synthetic_val.{suffix}").write_text(f"earlier {suffix}\n")
    failing_writes(monkeypatch, ".report_synthetic_val.md.*.tmp", errno.ENOSPC)
    result = run_cli(capsys, "evaluate", *tiny["model"], "--synthetic-samples", "2",
                     "--synthetic-size", "32x64", "--no-progress", "--out", out)
    assert_error(result, 1, f"cannot write {out / 'report_synthetic_val.md'}: No space left "
                            f"on device")
    assert "EPE" in result.stdout  # the metrics were printed before
    for suffix in ("json", "md"):
        assert (out / f"report_synthetic_val.{suffix}").read_text() == f"earlier {suffix}\n"
    assert leftovers(out) == []


def test_an_export_that_cannot_be_written(tmp_path, monkeypatch, capsys):
    out = tmp_path / "net.pt2"
    out.write_bytes(b"an earlier export")
    failing_writes(monkeypatch, ".net.pt2.*.tmp", errno.EDQUOT, room=2 ** 16)
    result = run_cli(capsys, "export", "--format", "pt2", "--untrained", "--model", "gwcnet-g",
                     "--maxdisp", "16", "--impl", "reference", "--height", "32", "--width", "64",
                     "--batch", "1", "--force", "--out", out)
    assert_error(result, 1, f"cannot write {out}: Disk quota exceeded")
    assert out.read_bytes() == b"an earlier export" and leftovers(tmp_path) == []


def _export_weights_module():
    spec = importlib.util.spec_from_file_location("export_weights",
                                                  REPO / "tools" / "export_weights.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def registry(tmp_path) -> Path:
    """weights/registry.json with one exported entry (weights from a tiny training run)."""
    from gwcnet.model import pretrained

    folder = tmp_path / "weights"
    folder.mkdir()
    path = folder / "registry.json"
    path.write_text(pretrained.REGISTRY_PATH.read_text())
    return path


def test_weight_registration_is_both_files_or_neither(base_run, registry, monkeypatch, capsys):
    """The registry cannot be written after the new weights were: the old weights stay (once
    they were replaced, and the registry's digest no longer matched them)."""
    tool = _export_weights_module()
    ckpt = base_run / LATEST
    assert tool.main([str(ckpt), "--registry", str(registry), "--no-eval"]) == 0
    capsys.readouterr()
    weights = next(registry.parent.glob("*.fp16.ckpt"))
    before = {p.name: sha(p) for p in registry.parent.iterdir()}
    failing_writes(monkeypatch, "*registry.json*.tmp", errno.ENOSPC)
    assert tool.main([str(ckpt), "--registry", str(registry), "--no-eval",
                      "--description", "another"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"export_weights: error: cannot write {registry}: No space left on "
                       f"device; {weights.name} and registry.json are unchanged"), err
    assert {p.name: sha(p) for p in registry.parent.iterdir()} == before


@needs_namespaces
def test_weight_registration_into_a_read_only_folder(base_run, registry, tmp_path):
    before = {p.name: sha(p) for p in registry.parent.iterdir()}
    proc = in_namespace('mount --bind -o ro "$REG" "$REG" || exit 99\n'
                        '"$PY" tools/export_weights.py "$CKPT" --registry "$REG/registry.json" '
                        '--no-eval', REG=registry.parent, CKPT=base_run / LATEST)
    result = Result(["export_weights"], proc.returncode, proc.stdout, proc.stderr)
    assert result.code == 1 and "Traceback" not in result.stderr, result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert re.fullmatch(rf"export_weights: error: cannot write {registry.parent}/\S+\.fp16\.ckpt: "
                        r"Read-only file system; \S+ and registry\.json are unchanged", last), last
    assert {p.name: sha(p) for p in registry.parent.iterdir()} == before


# --------------------------------------------------- faults inside a worker or a step

def test_a_fault_inside_a_data_loading_worker(run_copy):
    """An OSError in a DataLoader worker process (say, /dev/shm full): it arrived with the
    worker's traceback in its message, and the process then waited at exit, forever, for
    its workers (which ignore SIGTERM).  Now one line and the end, in a real process."""
    before = sha(run_copy / LATEST)
    argv = ["train", "--logdir", str(run_copy), *QUIET, "--max-steps", "4", "--resume",
            "--workers", "1"]
    driver = ("import errno, os, sys\n"
              "from gwcnet import cli\n"
              "from gwcnet.data.datasets import SyntheticDataset\n"
              "def load(self, index):\n"
              "    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))\n"
              "SyntheticDataset.load = load  # the forked worker inherits it\n"
              "sys.exit(cli.main(sys.argv[1:]))\n")
    try:
        proc = subprocess.run([sys.executable, "-c", driver, *argv], env=SUBPROCESS_ENV,
                              capture_output=True, text=True, timeout=180)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the process did not end: {exc.stderr}")
    assert_error(Result(argv, proc.returncode, proc.stdout, proc.stderr), 1,
                 "error: OSError: [Errno 28] No space left on device (in DataLoader worker "
                 "process 0)")
    assert_state_kept(run_copy, before, 2)


def test_a_fault_inside_a_training_step(run_copy, monkeypatch, capsys):
    before = sha(run_copy / LATEST)

    def step(self, batch, stop_requested):
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(TrainStep, "__call__", step)
    result = run_cli(capsys, "train", "--logdir", run_copy, *QUIET, "--max-steps", "4",
                     "--resume")
    assert_error(result, 1, "error: [Errno 5] Input/output error")
    assert_state_kept(run_copy, before, 2)


# -------------------------------------------------------------------------------- the lock

def test_the_lock_records_its_holder_and_goes_on_every_exit(tmp_path):
    with FolderLock(tmp_path, "train", command="gwcnet train --logdir x") as lock:
        record = json.loads((tmp_path / LOCK_NAME).read_text())
        assert (record["pid"], record["host"], record["what"], record["command"]) == (
            os.getpid(), socket.gethostname(), "train", "gwcnet train --logdir x")
        assert abs(record["started"] - time.time()) < 60 and lock.held
        with pytest.raises(CommandError) as refused:
            FolderLock(tmp_path, "evaluate", option="--out").acquire()
        assert refused.value.code == 2
        assert str(refused.value).startswith(
            f"--out {tmp_path} is in use by another gwcnet train (pid {os.getpid()} on host "
            f"{socket.gethostname()}, since ")
        assert str(refused.value).endswith(", command: gwcnet train --logdir x); wait for it "
                                           "to end, or choose another folder")
    assert not (tmp_path / LOCK_NAME).exists()
    for stop in (RuntimeError("a bug"), Interrupted(signal.SIGTERM)):
        with pytest.raises(type(stop)):
            with FolderLock(tmp_path):
                raise stop
        assert not (tmp_path / LOCK_NAME).exists()


def _write_lock(folder: Path, **fields) -> dict:
    record = {"what": "train", "pid": os.getpid(), "host": socket.gethostname(),
              "command": "gwcnet train", "started": time.time(), "token": "0" * 32, **fields}
    (folder / LOCK_NAME).write_text(json.dumps(record))
    return record


def test_a_stale_lock_is_taken_over_by_pid_not_by_age(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    for stale in ({"pid": int(dead)},                                    # ended
                  {"pid": os.getppid(), "pid_start": 1},                  # pid reused since
                  {"boot_id": "another boot"}):                           # before a reboot
        record = _write_lock(tmp_path, **stale)
        with FolderLock(tmp_path) as lock:
            assert lock.replaced == record
        assert not (tmp_path / LOCK_NAME).exists()
    # An hour-old lock of a live process is not stale.
    _write_lock(tmp_path, pid=os.getppid(), started=time.time() - 3600)
    with pytest.raises(CommandError, match=f"pid {os.getppid()} on host"):
        FolderLock(tmp_path).acquire()


def test_a_lock_of_another_host_or_unreadable_is_refused(tmp_path):
    before = _write_lock(tmp_path, host="elsewhere", pid=4242)
    with pytest.raises(CommandError) as refused:
        FolderLock(tmp_path, option="--logdir").acquire()
    assert str(refused.value).startswith(f"--logdir {tmp_path} is in use by gwcnet train on "
                                         f"another host (pid 4242 on host elsewhere, since ")
    assert str(refused.value).endswith(f"which cannot be checked from here; if it has ended, "
                                       f"delete {tmp_path / LOCK_NAME}")
    assert json.loads((tmp_path / LOCK_NAME).read_text()) == before
    (tmp_path / LOCK_NAME).write_text("half a rec")
    with pytest.raises(CommandError, match="holds a lock file that is not "
                                                         "readable .*delete that file"):
        FolderLock(tmp_path).acquire()


def test_only_rank_0_of_a_distributed_run_takes_the_lock(tmp_path):
    """The other ranks of one torchrun job write into rank 0's folder: never refused."""
    cpu = torch.device("cpu")
    with run_lock(tmp_path, Runtime(0, 2, 0, cpu)):
        with run_lock(tmp_path, Runtime(1, 2, 1, cpu)):
            assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    assert not (tmp_path / LOCK_NAME).exists()


def _refused(argv: list, holder: int) -> None:
    proc = subprocess.run([sys.executable, "-m", "gwcnet", *map(str, argv)], env=SUBPROCESS_ENV,
                          capture_output=True, text=True, timeout=600)
    assert_error(Result([str(a) for a in argv], proc.returncode, proc.stdout, proc.stderr), 2,
                 f"is in use by another gwcnet {argv[0]} (pid {holder} on host "
                 f"{socket.gethostname()}, since ", "; wait for it to end, or choose another "
                                                    "folder")


def _steps(logdir: Path) -> int:
    path = logdir / "steps.csv"
    return len(path.read_text().splitlines()) - 1 if path.is_file() else 0


def test_a_second_train_on_a_live_run_folder_is_refused(tmp_path, monkeypatch):
    """Once both wrote checkpoints, steps.csv and logs into one folder.  SIGTERM releases the
    lock; after kill -9 the next --resume takes the stale lock over."""
    monkeypatch.setitem(ENV, "OMP_NUM_THREADS", "1")
    logdir = tmp_path / "run"
    argv = ["train", "--logdir", logdir, *QUIET, "--max-steps", "10000"]
    first = start(argv, tmp_path)
    first.wait_until(lambda: _steps(logdir) >= 1, "the first step")
    _refused([*argv, "--resume"], first.proc.pid)
    first.proc.send_signal(signal.SIGTERM)
    assert first.finish().code == 143
    assert not (logdir / LOCK_NAME).exists()

    second = start([*argv, "--resume"], tmp_path)
    second.wait_until(lambda: (logdir / LOCK_NAME).is_file() and _steps(logdir) >= 1,
                      "the resumed run")
    second.proc.kill()
    second.finish()
    assert json.loads((logdir / LOCK_NAME).read_text())["pid"] == second.proc.pid
    proc = subprocess.run([sys.executable, "-m", "gwcnet", "train", "--logdir", str(logdir),
                           *QUIET, "--max-steps", str(_steps(logdir) + 1), "--resume"],
                          env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"took over the lock of gwcnet train (pid {second.proc.pid} on host" in proc.stderr
    assert not (logdir / LOCK_NAME).exists()


def test_a_second_evaluate_into_a_live_out_is_refused(tiny, tmp_path, monkeypatch):
    monkeypatch.setitem(ENV, "OMP_NUM_THREADS", "1")
    out = tmp_path / "eval"
    argv = ["evaluate", *tiny["model"], "--synthetic-size", "32x64", "--no-progress", "--out",
            out]
    first = start([*argv, "--synthetic-samples", "2000"], tmp_path)
    first.wait_until(lambda: any(line.startswith("evaluating ") for line in first.stdout),
                     "the evaluation started")
    _refused([*argv, "--synthetic-samples", "2"], first.proc.pid)
    first.proc.kill()
    first.finish()
    proc = subprocess.run([sys.executable, "-m", "gwcnet", *map(str, argv),
                           "--synthetic-samples", "2"], env=SUBPROCESS_ENV,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (out / "report_synthetic_val.json").is_file() and not (out / LOCK_NAME).exists()


def test_a_second_predict_into_a_live_out_is_refused(tiny, tmp_path, monkeypatch):
    monkeypatch.setitem(ENV, "OMP_NUM_THREADS", "1")
    data, out = tmp_path / "data", tmp_path / "pred"
    data.mkdir()
    for k in range(200):
        shutil.copy(tiny["left"], data / f"p{k:03d}.png")
    first = start(["predict", "--left", data, "--right", data, *tiny["model"], "--out", out],
                  tmp_path)
    first.wait_until(lambda: any(out.glob("*_color.png")), "the first pair was written")
    one = ["predict", "--left", tiny["left"], "--right", tiny["right"], *tiny["model"], "--out",
           out]
    _refused(one, first.proc.pid)
    first.proc.kill()
    first.finish()
    proc = subprocess.run([sys.executable, "-m", "gwcnet", *map(str, one)], env=SUBPROCESS_ENV,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert not (out / LOCK_NAME).exists()
