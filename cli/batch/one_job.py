"""Running one job, in whatever process runs it.

``run_job`` runs one job and never raises: a failure becomes ``{"status": "failed",
"error": "<one line>"}``. It removes nothing: the run functions write their outputs as
one transaction (``formats.atomic.output_transaction``; render and diff write one file
atomically, or none), so a failed job has written no output and touched no existing
file, and ``--skip-existing`` runs it again.
"""

import contextlib
import io
import itertools
import os
import resource
import sys
import threading
import time

from mocapfit.cli.common import logged_warnings
from mocapfit.errors import MocapfitError

from .job_types import CHECKS, run_function


def one_line(e):
    """A job's failure as the one line a batch prints and reports: mocapfit's own errors
    and the file system's refusals as the CLI words them; anything else is a bug and
    says so."""
    if isinstance(e, MocapfitError):
        text = str(e)
    elif isinstance(e, OSError) and e.strerror:
        # The file system's refusal (a long name, a full disk) in the words the CLI uses.
        text = f"{e.filename}: {e.strerror}" if e.filename is not None else e.strerror
    else:
        text = f"internal error: {type(e).__name__}: {e}"
    return " ".join(text.split())


def key_metrics(report):
    """The scalar facts of a run function's report worth a column in a batch log."""
    out = {}
    if not isinstance(report, dict):
        return out
    for k, v in report.items():
        if isinstance(v, (bool, int, float)):
            out[k] = v
    levels = report.get("levels")
    if isinstance(levels, list) and levels and isinstance(levels[-1], dict):
        out["levels"] = len(levels)
        for k in ("max_error", "max_error_pct_height"):
            if k in levels[-1]:
                out[k] = levels[-1][k]
    for name in ("metrics", "summary"):
        sub = report.get(name)
        if isinstance(sub, dict):
            for k, v in sub.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    out[f"{name}.{k}"] = v
    return out


def _peak_rss_mb():
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kb / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)


def _rss_mb():
    """This process's resident memory now (None where /proc is absent): what a job
    leaves behind, so a leak would show as growth from job to job."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return round(pages * os.sysconf("SC_PAGE_SIZE") / 2**20, 1)


_jobs_run = itertools.count(1)  # jobs run by this worker process (next() is atomic)


class _JobStderr:
    """sys.stderr for a process running jobs: what a job writes (its command's log
    lines, warnings) goes to that job's buffer, so that jobs running side by side (Dask
    worker threads) never interleave and the batch decides what to show; writes outside
    a job pass through."""

    def __init__(self, stream):
        self.stream = stream
        self.local = threading.local()

    def write(self, text):
        buf = getattr(self.local, "buf", None)
        return (buf or self.stream).write(text)

    def flush(self):
        if getattr(self.local, "buf", None) is None:
            self.stream.flush()

    @property
    def encoding(self):
        # A job's buffer takes any text (click would otherwise rewrap an ASCII stream's
        # binary buffer and write past the capture).
        return "utf-8" if getattr(self.local, "buf", None) is not None else self.stream.encoding

    def __getattr__(self, name):
        return getattr(self.stream, name)


_capture_lock = threading.Lock()


@contextlib.contextmanager
def _captured_stderr():
    with _capture_lock:
        if not isinstance(sys.stderr, _JobStderr):
            sys.stderr = _JobStderr(sys.stderr)
        proxy = sys.stderr
    buf = proxy.local.buf = io.StringIO()
    try:
        yield buf
    finally:
        proxy.local.buf = None


def run_job(job):
    """Run one job; returns its result dict (never raises for the job's own failure).
    The result's "log" holds the lines the job's command wrote to stderr. Nothing is
    removed after a failure: the run function's outputs are one transaction, so a
    failed job wrote none of them, and a file that changed meanwhile is someone else's."""
    t0 = time.perf_counter()
    result = {"index": job["index"], "id": job["id"], "type": job["type"], "inputs": job["inputs"],
              "outputs": job["outputs"]}
    if job.get("error"):
        return {**result, "status": "failed", "error": job["error"], "seconds": 0.0}
    with _captured_stderr() as buf, logged_warnings():  # a reader's warning: one line of the job's log
        try:
            report = run_function(job["type"])(**job["kwargs"])
            result.update(status="ok", metrics=key_metrics(report))
            if job["type"] in CHECKS and isinstance(report, dict) and report.get("within_tolerance") is False:
                # A regression check that does not pass fails its job (and the batch).
                text = f"{report['a']} vs {report['b']}: " + "; ".join(report["summary"].splitlines())
                result.update(status="failed", error=" ".join(text.split()))
        except Exception as e:  # noqa: BLE001 - a job's failure is data, not a crash
            result.update(status="failed", error=one_line(e))
    result["seconds"] = round(time.perf_counter() - t0, 4)
    result["log"] = buf.getvalue().splitlines()
    result["worker_rss_mb"] = _rss_mb()
    result["worker_peak_rss_mb"] = max(_peak_rss_mb(), result["worker_rss_mb"] or 0.0)
    result["pid"] = os.getpid()
    result["worker_job"] = next(_jobs_run)
    return result
