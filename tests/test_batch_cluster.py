"""`batch --scheduler`: the same per-file tasks on a Dask LocalCluster on loopback."""

from __future__ import annotations

import distributed  # the 'cluster' extra; the 'test' extra includes it, so CI runs these
import pytest
from batch_cli import batch, output_files
from batch_tree import make_tree

pytestmark = pytest.mark.slow  # end-to-end runs in subprocesses; `pytest -m "not slow"` leaves them out of a quick loop


STALLS = "stalls.glb"  # the one file whose worker stalls until stopped (worker.STALL_VARIABLE)


@pytest.fixture(scope="module")
def cluster():
    # The Dask workers' environment, which their batch workers inherit, names the file that stalls.
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        dashboard_address=None,
        env={"TANGENTBAKE_WORKER_STALL": STALLS},
    ) as local:
        yield local.scheduler_address


def _comparable(run):
    """Records without what legitimately differs between runs (timings, memory)."""
    keep = ("path", "status", "reason", "output", "files", "error", "options", "counts", "input_hash")
    return sorted(({k: r.get(k) for k in keep} for r in run.records), key=lambda r: r["path"])


def test_dask_run_equals_the_local_run(cluster, tmp_path):
    src = tmp_path / "src"
    make_tree(src, 60, fixture_copies=1)
    local = batch(src, "-o", tmp_path / "local", "--jobs", 2, "-q")
    remote = batch(src, "-o", tmp_path / "dask", "--scheduler", cluster, "--timeout", 60, "-q")
    assert remote.exit_code == local.exit_code == 1
    assert remote.summary["scheduler"] == cluster and remote.summary["workers_started"] >= 1
    assert _comparable(remote) == _comparable(local)
    assert output_files(tmp_path / "dask") == output_files(tmp_path / "local")
    # Same manifest: a local run after the cluster run has nothing to do, and the reverse.
    assert batch(src, "-o", tmp_path / "dask", "-q").summary["tasks"] == 0
    assert batch(src, "-o", tmp_path / "local", "--scheduler", cluster, "-q").summary["tasks"] == 0


def test_dask_timeout_is_that_files_failure(cluster, tmp_path):
    from batch_tree import write_glb

    from tangentbake.bench import generate

    src = tmp_path / "src"
    src.mkdir()
    # STALLS's worker never finishes, on any machine; the small file takes hundredths of a second.
    mesh, _ = generate.torus(8, 6)
    write_glb(src / STALLS, mesh)
    write_glb(src / "small.glb", mesh)
    run = batch(src, "-o", tmp_path / "out", "--scheduler", cluster, "--timeout", 1, "--method", "mikktspace", "-q")
    stalled = run.by_path()[STALLS]
    assert stalled["status"] == "failed" and stalled["error"]["code"] == "timeout"
    assert stalled["error"]["message"] == f"{src / STALLS}: took longer than --timeout 1 s; its worker was stopped"
    assert run.by_path()["small.glb"]["status"] == "ok", run.by_path()["small.glb"]
    assert run.exit_code == 1 and not (tmp_path / "out" / STALLS).exists()
    # Without the stall (a local run, whose workers do not inherit the cluster's environment) it bakes.
    again = batch(src, "-o", tmp_path / "out", "--timeout", 60, "--method", "mikktspace", "-q")
    assert again.with_status("ok") == [STALLS] and again.exit_code == 0


def test_unreachable_scheduler_is_a_usage_error(tmp_path):
    src = tmp_path / "src"
    make_tree(src, 3, bad=False)
    from click.testing import CliRunner

    from tangentbake.cli import main

    result = CliRunner().invoke(main, ["batch", str(src), "-o", str(tmp_path / "out"), "--scheduler", "tcp://127.0.0.1:9"])
    assert result.exit_code == 2
    assert result.stderr.startswith("tangentbake: error: --scheduler tcp://127.0.0.1:9: cannot connect to the Dask scheduler")
