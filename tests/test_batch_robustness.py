"""Batch under abuse: kill -9 at random moments, SIGTERM, hangs, crashed and memory-starved workers."""

from __future__ import annotations

import os
import random
import signal
import time

import psutil
import pytest
from batch_cli import batch, batch_process, output_files, parse
from batch_tree import make_tree, write_glb

from tangentbake.bench import generate

pytestmark = pytest.mark.slow  # end-to-end runs in subprocesses; `pytest -m "not slow"` leaves them out of a quick loop


@pytest.fixture(scope="module")
def small_tree(tmp_path_factory):
    """~200 files (a few broken) and the outputs of one uninterrupted reference run."""
    root = tmp_path_factory.mktemp("batch_kill")
    src = root / "src"
    info = make_tree(src, 190, fixture_copies=1)
    reference = root / "reference"
    started = time.perf_counter()
    run = batch(src, "-o", reference, "--jobs", 2, "-q")
    assert run.exit_code == 1 and run.summary["ok"] == len(info["good"])
    return src, reference, info, time.perf_counter() - started


def _descendants(pid: int) -> list[psutil.Process]:
    try:
        return psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []


def _grandchildren(pid: int) -> list[psutil.Process]:
    """Descendants that are not direct children (a process may exit while we look at it)."""
    found = []
    for process in _descendants(pid):
        try:
            if process.ppid() != pid:
                found.append(process)
        except psutil.NoSuchProcess:
            pass
    return found


def _wait_gone(processes, timeout=10.0) -> list:
    _, alive = psutil.wait_procs(processes, timeout=timeout)
    return alive


def _assert_only_complete_outputs(out, reference_files):
    """Every visible file in OUT is byte-identical to the reference run's file of that name."""
    for relative, data in output_files(out).items():
        assert data == reference_files[relative], f"{relative} differs from the uninterrupted run's output"


def test_kill_9_at_random_moments_never_leaves_a_partial_output(small_tree, tmp_path):
    src, reference, info, seconds = small_tree
    reference_files = output_files(reference)
    out = tmp_path / "out"
    rng = random.Random(20260614)
    for attempt in range(6):
        process = batch_process(src, "-o", out, "--jobs", 2, "-q", start_new_session=True)
        time.sleep(rng.uniform(0.05, max(seconds, 0.5)))
        children = _descendants(process.pid)
        if attempt % 2:
            os.killpg(process.pid, signal.SIGKILL)  # the whole process group, workers included
        else:
            process.kill()  # the batch alone: its workers must notice and go
        process.wait()
        process.stdout.close()
        process.stderr.close()
        assert _wait_gone(children) == [], "workers outlived a killed batch"
        _assert_only_complete_outputs(out, reference_files)
    run = batch(src, "-o", out, "--jobs", 2, "-q")
    assert run.exit_code == 1
    assert sorted(r["path"] for r in run.records if r["status"] in ("ok", "skipped")) == info["good"]
    assert output_files(out) == reference_files
    # The manifest after all that is trusted: nothing left to do.
    again = batch(src, "-o", out, "-q")
    assert again.summary["tasks"] == 0 and len(again.with_status("skipped")) == len(info["good"])
    leftovers = [p for p in out.rglob(".*") if not p.name.startswith(".tangentbake-")]
    assert leftovers == []


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGINT])
def test_sigterm_and_sigint_stop_cleanly_and_the_next_run_finishes(small_tree, tmp_path, number):
    src, reference, info, seconds = small_tree
    out = tmp_path / "out"
    process = batch_process(src, "-o", out, "--jobs", 1)
    # Signal once 20 files are done (records stream out as files finish), well before the end.
    head = [process.stdout.readline() for _ in range(20)]
    process.send_signal(number)
    stdout, stderr = process.communicate(timeout=30)
    assert process.returncode == 128 + number, stderr
    records, summary = parse("".join(head) + stdout)
    assert summary["interrupted"] and "interrupted" in stderr
    _assert_only_complete_outputs(out, output_files(reference))
    done = {r["path"] for r in records if r["status"] == "ok"}
    run = batch(src, "-o", out, "-q")
    assert done <= set(run.with_status("skipped"))
    assert set(run.with_status("ok")) == set(info["good"]) - done
    assert output_files(out) == output_files(reference)


def _big_tree(root, triangles=600_000):
    src = root / "src"
    (src / "small").mkdir(parents=True)
    primitive, _ = generate.sphere_mesh(triangles)
    write_glb(src / "a_big.glb", primitive)
    for i in range(3):
        small, _ = generate.torus(8 + i, 6)
        write_glb(src / "small" / f"t{i}.glb", small)
    return src


def test_a_file_past_the_timeout_fails_alone_and_is_retried_next_time(tmp_path, monkeypatch):
    # The big file's worker stalls until stopped (TANGENTBAKE_WORKER_STALL), so it is past any
    # time-out on any machine; the small files take a few hundredths, far inside it.
    src = _big_tree(tmp_path, 20_000)
    monkeypatch.setenv("TANGENTBAKE_WORKER_STALL", "a_big.glb")
    run = batch(src, "-o", tmp_path / "out", "--jobs", 1, "--timeout", 1, "--method", "mikktspace", "-q")
    record = run.by_path()["a_big.glb"]
    assert record["status"] == "failed" and record["error"]["code"] == "timeout"
    assert record["error"]["message"] == f"{src / 'a_big.glb'}: took longer than --timeout 1 s; its worker was stopped"
    assert run.with_status("ok") == ["small/t0.glb", "small/t1.glb", "small/t2.glb"], [r.get("error") for r in run.records]
    assert run.exit_code == 1 and not (tmp_path / "out" / "a_big.glb").exists()
    assert run.summary["workers_started"] >= 2  # the stopped worker was replaced
    assert [p.name for p in (tmp_path / "out").iterdir() if p.name.endswith(".tmp")] == []
    # A timeout depends on the machine, so it is not remembered: the next run tries again.
    monkeypatch.delenv("TANGENTBAKE_WORKER_STALL")
    again = batch(src, "-o", tmp_path / "out", "--jobs", 1, "--timeout", 120, "--method", "mikktspace", "-q")
    assert again.with_status("ok") == ["a_big.glb"] and again.exit_code == 0
    assert again.with_status("skipped") == ["small/t0.glb", "small/t1.glb", "small/t2.glb"]


def test_a_worker_that_dies_is_that_files_failure(tmp_path):
    src = _big_tree(tmp_path, 20_000)
    marker = tmp_path / "stalled"
    # The worker holding the big file says so (its pid in MARKER) and waits to be killed.
    env = {**os.environ, "TANGENTBAKE_WORKER_STALL": f"a_big.glb={marker}"}
    process = batch_process(src, "-o", tmp_path / "out", "--jobs", 1, "-q", env=env)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not marker.exists() and process.poll() is None:
        time.sleep(0.02)
    assert marker.exists(), "the worker never reached the big file"
    worker = psutil.Process(int(marker.read_text()))
    assert worker.pid in [p.pid for p in _grandchildren(process.pid)]  # batch -> zygote -> worker
    worker.send_signal(signal.SIGKILL)
    stdout, stderr = process.communicate(timeout=120)
    records, summary = parse(stdout)
    by_path = {r["path"]: r for r in records}
    assert by_path["a_big.glb"]["error"]["code"] == "crash"
    assert "the worker process was killed by SIGKILL" in by_path["a_big.glb"]["error"]["message"]
    assert sorted(r["path"] for r in records if r["status"] == "ok") == ["small/t0.glb", "small/t1.glb", "small/t2.glb"]
    assert summary["ok"] == 3
    assert process.returncode == 1 and summary["workers_started"] >= 2


def test_max_memory_turns_an_allocation_into_that_files_failure(tmp_path):
    src = _big_tree(tmp_path, 1_000_000)
    run = batch(src, "-o", tmp_path / "out", "--jobs", 1, "--max-memory", "400M", "-q")
    record = run.by_path()["a_big.glb"]
    assert record["error"]["code"] in ("memory", "crash"), record["error"]
    if record["error"]["code"] == "memory":
        assert record["error"]["message"].startswith(f"{src / 'a_big.glb'}: out of memory")
    else:  # pragma: no cover - a C extension that aborts instead of raising MemoryError
        assert "possibly out of memory" in record["error"]["message"]
    # The small files after it get a fresh worker and succeed.
    assert run.with_status("ok") == ["small/t0.glb", "small/t1.glb", "small/t2.glb"]
    assert run.summary["peak_worker_rss_mb"] < 400


def test_workers_are_recycled_after_max_tasks_per_child(small_tree, tmp_path):
    src, reference, info, _ = small_tree
    run = batch(src, "-o", tmp_path / "out", "--jobs", 2, "--max-tasks-per-child", 20, "-q")
    tasks = run.summary["tasks"]
    assert run.summary["workers_started"] >= tasks // 20
    assert output_files(tmp_path / "out") == output_files(reference)


def test_a_killed_zygote_costs_only_the_files_in_flight(small_tree, tmp_path):
    src, reference, info, _ = small_tree
    out = tmp_path / "out"
    process = batch_process(src, "-o", out, "--jobs", 2)
    head = [process.stdout.readline() for _ in range(20)]  # 20 files done: the run is going
    zygotes = [p for p in psutil.Process(process.pid).children() if "tangentbake.batch.worker" in " ".join(p.cmdline())]
    assert len(zygotes) == 1
    zygotes[0].send_signal(signal.SIGKILL)
    stdout, stderr = process.communicate(timeout=120)
    records, summary = parse("".join(head) + stdout)
    crashed = [r for r in records if r["status"] == "failed" and r["error"]["code"] == "crash"]
    # Only files running in a worker of the killed zygote fail: one per worker, and on a loaded
    # machine also a re-sent file already running in a worker that the dying zygote had just
    # forked; never more than the workers' queues could hold. The rest are re-sent and succeed.
    from tangentbake.batch.pool import PREFETCH_SHORT

    assert 1 <= len(crashed) <= 2 * PREFETCH_SHORT, [r["error"] for r in crashed]
    assert all(
        "died with the zygote process that forked it, which was killed by SIGKILL" in r["error"]["message"] for r in crashed
    )
    # A file in flight may be a broken one: it crashes with the rest, and is judged next time.
    lost = {r["path"] for r in crashed}
    assert lost <= set(info["good"]) | set(info["bad"])
    assert summary["ok"] == len(set(info["good"]) - lost)
    for r in records:
        if r["path"] in info["bad"] and r["path"] not in lost:
            assert r["status"] == "failed" and r["error"]["code"] == info["bad"][r["path"]], r
    _assert_only_complete_outputs(out, output_files(reference))
    run = batch(src, "-o", out, "-q")
    assert sorted(run.with_status("ok")) == sorted(lost & set(info["good"]))
    again = run.by_path()
    assert all(again[path]["error"]["code"] == info["bad"][path] for path in lost & set(info["bad"]))
    assert output_files(out) == output_files(reference)
