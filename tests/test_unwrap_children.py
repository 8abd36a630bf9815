"""xatlas runs in child processes, and a child that a signal stops is replaced (unwrap_workers).

The crash is made on purpose: TANGENTBAKE_CHILD_FAULTS names a file holding a count, and a child
about to run a job while the count is above zero takes one from it and stops itself with
SIGSEGV (unwrap_workers.fault). Every test ends the atlas child it started, so the next one
starts without the variable."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tangentbake.ingest.unwrap_workers as W
from tangentbake.errors import InputError, InternalError
from tangentbake.ingest.unwrap import unwrap, unwrap_many

ROOT = Path(__file__).resolve().parents[1]


def _sphere(rows=24, cols=32, radius=1.0, rough=0.0, seed=0):
    theta = np.linspace(0.0, np.pi, rows + 1)
    phi = np.linspace(0.0, 2 * np.pi, cols, endpoint=False)
    t, p = np.meshgrid(theta[1:-1], phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    points = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]]) * radius
    if rough:
        points = points + rough * np.random.default_rng(seed).standard_normal(points.shape)
    faces = []
    for j in range(cols):
        faces.append([0, 1 + j, 1 + (j + 1) % cols])
    for i in range(rows - 2):
        for j in range(cols):
            a, b = 1 + i * cols + j, 1 + i * cols + (j + 1) % cols
            faces += [[a, a + cols, b], [b, a + cols, b + cols]]
    last = len(points) - 1
    for j in range(cols):
        faces.append([1 + (rows - 2) * cols + (j + 1) % cols, 1 + (rows - 2) * cols + j, last])
    return points, np.array(faces, dtype=np.int64)


@pytest.fixture(params=["fork", "spawn"])
def way(request, monkeypatch):
    """Both ways a task leaves the process: a forked copy, and the atlas child (a process of
    its own, used where forking is not safe). The fork is forced: an earlier test of the suite
    can leave an idle thread behind (Dask's offload thread), which would turn it off."""
    if request.param == "spawn":
        monkeypatch.setattr(W, "_can_fork", lambda: False)
    else:
        if not sys.platform.startswith("linux"):
            pytest.skip("the forked copy is used on Linux only")
        monkeypatch.setattr(W, "_can_fork", lambda: True)
    W.close()
    yield request.param
    W.close()


@pytest.fixture
def faults(tmp_path, monkeypatch, way):
    """set(count): the next ``count`` jobs of child processes started from now crash; returns
    a reader of the count left."""
    path = tmp_path / "faults"
    path.write_text("0")
    monkeypatch.setenv("TANGENTBAKE_CHILD_FAULTS", str(path))
    W.close()  # the atlas child started next sees the variable

    def set_count(count: int):
        path.write_text(str(count))
        return lambda: int(path.read_text())

    yield set_count
    W.close()


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)
        else:
            assert x == y


def test_xatlas_never_runs_in_the_calling_process(monkeypatch, way):
    import xatlas

    positions, faces = _sphere(rough=0.01)
    expected = unwrap(positions, faces)
    real, caller = xatlas.Atlas, os.getpid()

    def guarded(*args, **kwargs):  # a forked copy inherits the guard, with a pid of its own
        if os.getpid() == caller:
            raise AssertionError("an xatlas atlas was made in the calling process")
        return real(*args, **kwargs)

    monkeypatch.setattr(xatlas, "Atlas", guarded)
    _same(unwrap(positions, faces), expected)
    assert (W._ATLAS_CHILD.child is None) == (way == "fork")  # the way named is the way taken


def test_the_atlas_child_is_started_once_and_kept(monkeypatch):
    monkeypatch.setattr(W, "_can_fork", lambda: False)
    W.close()
    positions, faces = _sphere(rough=0.01)
    W.prestart()
    first = W._ATLAS_CHILD.child.process.pid
    unwrap(positions, faces)
    unwrap(positions, faces)
    assert W._ATLAS_CHILD.child.process.pid == first
    assert W._ATLAS_CHILD.child.process.poll() is None
    W.close()
    assert W._ATLAS_CHILD.child is None


def test_a_forked_copy_is_used_only_where_this_process_runs_one_thread():
    import threading

    assert W._can_fork() == (sys.platform.startswith("linux") and threading.active_count() == 1)
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not W._can_fork()
    finally:
        stop.set()
        other.join()


@pytest.mark.parametrize("crashes", [1, W.ATTEMPTS - 1])
def test_a_child_a_signal_stops_is_replaced_and_the_atlas_is_the_same(faults, crashes):
    positions, faces = _sphere(rough=0.01)
    report_expected, report = {}, {}
    expected = unwrap(positions, faces, report=report_expected)
    W.close()
    left = faults(crashes)
    got = unwrap(positions, faces, report=report)
    assert left() == 0  # every planned crash happened
    _same(got, expected)
    assert report == report_expected


def test_a_child_stopped_on_every_attempt_is_an_internal_error_naming_the_signal(faults):
    positions, faces = _sphere(rough=0.01)
    left = faults(W.ATTEMPTS)
    with pytest.raises(InternalError, match=rf"a worker process died \({W.ATTEMPTS} times in a row\) \(.*SIGSEGV\)"):
        unwrap(positions, faces)
    assert left() == 0
    faults(0)
    W.close()
    assert len(unwrap(positions, faces)) == 3  # the next unwrap starts a healthy child


def test_many_children_survive_crashes_with_the_same_answers(faults, monkeypatch):
    import importlib

    U = importlib.import_module("tangentbake.ingest.unwrap")  # the module, not the function
    meshes = [_sphere(rough=0.01, seed=k) for k in range(3)] + [(np.zeros((3, 3)), np.array([[0, 1, 2]]))]
    monkeypatch.setattr(U, "MANY_MIN_TRIANGLES", 0)
    expected = unwrap_many(meshes)
    assert isinstance(expected[3], InputError)
    left = faults(2)
    U.set_many_workers(2)
    try:
        done = []
        got = unwrap_many(meshes, advance=done.append)
    finally:
        U.set_many_workers(None)
    assert left() == 0
    assert sorted(done) == sorted(len(f) for _, f in meshes)
    assert isinstance(got[3], InputError) and got[3].problem == expected[3].problem
    for a, b in zip(got[:3], expected[:3]):
        _same(a[:3], b[:3])
        assert a[3] == b[3]


def test_charting_on_worker_processes_survives_a_crash(faults):
    positions, faces = _sphere(rows=48, cols=64, rough=0.01)
    expected = unwrap(positions, faces, workers=2)
    left = faults(1)
    _same(unwrap(positions, faces, workers=2), expected)
    assert left() == 0


def test_a_bake_survives_a_crash_of_xatlas_with_the_same_bytes(tmp_path):
    positions, faces = _sphere(rough=0.01)
    source = tmp_path / "ball.obj"
    source.write_text(
        "".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in positions.tolist())
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces.tolist())
    )
    counts = tmp_path / "faults"
    outputs = []
    for crashes in (0, 1):
        counts.write_text(str(crashes))
        env = dict(os.environ, TANGENTBAKE_CHILD_FAULTS=str(counts))
        out = tmp_path / f"out{crashes}.glb"
        done = subprocess.run(
            [sys.executable, "-m", "tangentbake", "bake", str(source), "-o", str(out), "--json"],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert done.returncode == 0, done.stderr[-2000:]
        assert json.loads(done.stdout)
        assert counts.read_text() == "0"
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]


LARGE = 300_000  # bytes of one answer: four of them are more than a pipe holds


def _large_answers(done_write: int):
    """run_task's stand-in for the spool tests: each answer LARGE bytes, and after the last
    task the copy says so on ``done_write`` (it has written every answer without being read)."""

    def run(kind, payload):
        answer = ("ok", bytes([payload]) * LARGE)
        if payload == 3:
            os.write(done_write, b"!")
        return answer

    return run


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the forked copy is used on Linux only")
def test_the_forked_copy_answers_everything_while_the_caller_reads_nothing(monkeypatch):
    import select

    monkeypatch.setattr(W, "_can_fork", lambda: True)
    done_read, done_write = os.pipe()
    try:
        answers = W.call_many([("big", k) for k in range(4)], _large_answers(done_write))
        # 1.2 MB of answers, nothing read yet: on a bare pipe the copy would stop at 64 KiB
        ready, _, _ = select.select([done_read], [], [], 120)
        assert ready == [done_read] and os.read(done_read, 1) == b"!"
        assert [value for _, value in answers] == [bytes([k]) * LARGE for k in range(4)]
    finally:
        os.close(done_read)
        os.close(done_write)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the forked copy is used on Linux only")
@pytest.mark.parametrize("full_after", [0, 1, 3])
def test_answers_go_on_the_pipe_once_the_spool_takes_no_more(monkeypatch, full_after):
    monkeypatch.setattr(W, "_can_fork", lambda: True)
    real, writes = os.pwrite, [0]

    def pwrite(descriptor, data, offset):  # in the copy: the spool full after full_after answers
        if writes[0] >= full_after:
            raise OSError(28, "No space left on device")
        writes[0] += 1
        return real(descriptor, data, offset)

    monkeypatch.setattr(W.os, "pwrite", pwrite)
    spooled = []
    unspool = W._Unspooler.next

    def next_message(self):  # an answer read from the spool moves the caller's place in it
        start = self.start
        message = unspool(self)
        spooled.append(self.start > start)
        return message

    monkeypatch.setattr(W._Unspooler, "next", next_message)
    done_read, done_write = os.pipe()
    try:
        answers = list(W.call_many([("big", k) for k in range(5)], _large_answers(done_write)))
    finally:
        os.close(done_read)
        os.close(done_write)
    assert [value for _, value in answers] == [bytes([k]) * LARGE for k in range(5)]
    assert spooled[:5] == [k < full_after for k in range(5)]
