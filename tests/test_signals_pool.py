"""Pool workers die with their parent: after SIGKILL of ``batch -j 2`` no job goes on to
write an output (cli/batch/executors.py: a watchdog thread waiting on a pidfd of the batch
process, PR_SET_PDEATHSIG where the pool's parent is the batch itself). Every wait is
for an event: a FIFO opened, a worker process's exit (pidfd)."""

import contextlib
import json
import os
import select
import signal
import subprocess
import sys

import pytest
from conftest import FIXTURES, time_limit

pytestmark = pytest.mark.skipif(not hasattr(os, "pidfd_open") or not os.path.isdir("/proc"),
                                reason="needs Linux /proc and pidfd_open to watch the workers")
CLIP = FIXTURES / "cmu_131_03_starthopstop_max.bvh"


def descendants(pid):
    """Every process below ``pid`` (from /proc: the forkserver and its workers)."""
    parent_of = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as f:
                    parent_of[int(name)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    found, frontier = [], {pid}
    while frontier:
        kids = {p for p, pp in parent_of.items() if pp in frontier}
        found += sorted(kids)
        frontier = kids
    return found


def wait_gone(pids, timeout):
    """Wait (for each process's exit event, not by polling) until every one of ``pids``
    has ended; the ones still running after ``timeout`` seconds overall."""
    fds = {}
    for pid in pids:
        try:
            fds[pid] = os.pidfd_open(pid)
        except ProcessLookupError:
            pass
    try:
        while fds:
            ready, _, _ = select.select(list(fds.values()), [], [], timeout)
            if not ready:
                break
            for pid in [p for p, fd in fds.items() if fd in ready]:
                os.close(fds.pop(pid))
        return sorted(fds)
    finally:
        for fd in fds.values():
            os.close(fd)


def test_sigkill_of_a_batch_leaves_no_worker_writing(tmp_path):
    # Each job reads a FIFO: the test's open of its writing end returns when a worker
    # has opened it (the event: both workers are inside a job), and the job can go no
    # further than the test lets it. Before, the workers outlived the killed batch
    # (blocked here for ever; given their input they wrote their outputs).
    fifos = [tmp_path / f"in{k}.bvh" for k in range(2)]
    for f in fifos:
        os.mkfifo(f)
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"jobs": [{"type": "convert", "input": [str(f) for f in fifos],
                                          "output": "out/clip_{index}.bvh"}]}))
    proc = subprocess.Popen([sys.executable, "-m", "mocapfit", "batch", str(plan), "--jobs", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    writers, workers = [], []
    try:
        with time_limit(60):  # a hang guard (the batch failing before the jobs start), not a speed check
            writers = [open(f, "wb") for f in fifos]
        workers = descendants(proc.pid)
        proc.kill()
        proc.wait()
        assert len(workers) >= 3  # the forkserver and both workers at least
        assert wait_gone(workers, timeout=20) == []
        for w in writers:  # the jobs' input, now that no one reads it
            with contextlib.suppress(BrokenPipeError):
                w.write(CLIP.read_bytes())
                w.close()
        assert sorted(p.name for p in (tmp_path / "out").iterdir()) == []
    finally:
        for w in writers:
            with contextlib.suppress(OSError):
                w.close()
        for pid in workers + [proc.pid]:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)


def test_a_mistyped_scheduler_is_one_line_before_any_work(tmp_path):
    pytest.importorskip("distributed")
    from click.testing import CliRunner

    from mocapfit.cli.main import cli

    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"jobs": [{"type": "convert", "input": str(CLIP), "output": "out/a.bvh"}]}))
    for address, why in (("nonsense", "missing port number in address 'nonsense'"),
                         ("foo://x:1", "unknown scheme 'foo://' (known: inproc, tcp, tls, ucx, ws, wss)")):
        r = CliRunner().invoke(cli, ["batch", str(plan), "--scheduler", address])
        assert r.exit_code == 2 and r.stdout == ""  # a refused option value: a usage error
        assert r.stderr == (f"mocapfit: error: Invalid value for '--scheduler': '{address}' is not a Dask "
                            f"scheduler address ({why}; expected e.g. tcp://farm-head:8786)\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plan.json"]  # not even the output folder
