"""The batch job runner behind ``mocapfit batch``: a plan's jobs run, their results
gathered in plan order into one report.

The parts, one job each: ``plans`` expands a plan into jobs (reading it with
``plan_files``, options through ``plan_options``, paths through ``templates``,
output clashes through ``collisions``); ``one_job`` runs one job in whatever process
gets it; ``executors`` are the local pool and Dask; ``main_guard`` refuses a script's
unguarded local run. The names other code imports from here (``run_batch``,
``expand_plan``, ``run_job``, ...) stay importable from here.
"""

import contextlib
import os
import time

from mocapfit import __version__
from mocapfit.cli.common import sigterm_interrupts
from mocapfit.errors import InputError

from .executors import run_dask, run_local, scheduler_address, stop_pool, worker_init
from .job_types import JOB_TYPES
from .main_guard import check_main_guard
from .one_job import one_line, run_job
from .plan_files import load_plan
from .plan_options import API_ONLY
from .plans import expand_plan

__all__ = ["API_ONLY", "JOB_TYPES", "expand_plan", "load_plan", "outputs_exist", "run_batch", "run_job",
           "run_local", "stop_pool", "worker_init"]


def outputs_exist(job):
    """Whether ``--skip-existing`` may skip ``job``: a job's outputs are one transaction,
    so all of them there means it ran; a check writes nothing, so it always runs."""
    return bool(job["outputs"]) and all(os.path.exists(p) for p in job["outputs"])


def _make_folders(job, results, made):
    """Create the folders of ``job``'s outputs (appending those made to ``made``, so that
    the ones a failed job leaves empty are removed: ``_remove_empty``); where the file
    system refuses (a name too long, a file in the way, a read-only folder), record the
    job as failed (one line) and return True: that job does not run, the others do."""
    for d in sorted({os.path.dirname(p) for p in job["outputs"]}):
        missing, up = [], d
        while up and not os.path.isdir(up) and up != os.path.dirname(up):
            missing.append(up)
            up = os.path.dirname(up)
        try:
            os.makedirs(d, exist_ok=True)
            made.extend(missing)
        except OSError as e:
            results[job["index"]] = {"index": job["index"], "id": job["id"], "type": job["type"],
                                     "inputs": job["inputs"], "outputs": job["outputs"], "status": "failed",
                                     "error": one_line(InputError(f"cannot create the output folder: {e.strerror}",
                                                                  d)),
                                     "seconds": 0.0}
            return True
    return False


def _remove_empty(folders):
    """Remove those of ``folders`` (made by this run) that are empty, deepest first."""
    for d in sorted(set(folders), key=len, reverse=True):
        with contextlib.suppress(OSError):
            os.rmdir(d)


def run_batch(plan, jobs=None, scheduler=None, skip_existing=False, dry_run=False, on_result=None,
              on_plan=None, tasks_per_worker=None, on_jobs=None):
    """Run a plan (a path, "-" or an already loaded dict with ``"_path"``).

    jobs: local worker processes (default: the CPU count); scheduler: a Dask scheduler
    address (the local pool when None). on_result(result): called for each job in plan
    order as soon as it and every job before it are done (for streaming JSON lines);
    on_plan(count): called once the plan is expanded; on_jobs(jobs): then, with its jobs,
    before any runs (``mocapfit batch`` checks its --report against every job's files).
    Returns the batch report: version, options, every job's result, a summary.
    From a script, a local run must be under ``if __name__ == "__main__":`` (its
    workers re-import the script); unguarded, it raises MocapfitError at once.
    """
    t0 = time.perf_counter()
    if scheduler is None and not dry_run:
        check_main_guard()
    elif scheduler is not None and not hasattr(scheduler, "submit"):
        scheduler_address(scheduler)  # a mistyped address: one line now, before any plan is read
    if isinstance(plan, dict):
        plan_path = plan.get("_path", "-")
        data = plan
    else:
        plan_path, data = str(plan), load_plan(plan)
    todo = expand_plan(data, plan_path)
    if on_jobs:
        on_jobs(todo)
    if on_plan:
        on_plan(len(todo))
    processes = jobs or (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()) or 1
    options = {"jobs": None if scheduler else processes, "scheduler": str(scheduler) if scheduler else None,
               "skip_existing": skip_existing, "dry_run": dry_run, "tasks_per_worker": tasks_per_worker}
    results = [None] * len(todo)
    pending = []
    for j in todo:
        if skip_existing and not j.get("error") and outputs_exist(j):
            results[j["index"]] = {"index": j["index"], "id": j["id"], "type": j["type"], "inputs": j["inputs"],
                                   "outputs": j["outputs"], "status": "skipped", "seconds": 0.0}
        elif dry_run:
            results[j["index"]] = {"index": j["index"], "id": j["id"], "type": j["type"], "inputs": j["inputs"],
                                   "outputs": j["outputs"], "status": "planned" if not j.get("error") else "failed",
                                   "kwargs": j["kwargs"], **({"error": j["error"]} if j.get("error") else {})}
        else:
            pending.append(j)
    emitted = 0

    def flush():
        nonlocal emitted
        while emitted < len(results) and results[emitted] is not None:
            if on_result:
                on_result(results[emitted])
            emitted += 1

    made = []  # output folders this run created
    pending = [j for j in pending if not _make_folders(j, results, made)]
    flush()
    if pending:
        stream = run_dask(pending, scheduler) if scheduler else run_local(pending, min(processes, len(pending)),
                                                                          tasks_per_worker)
        with sigterm_interrupts():
            try:
                for r in stream:
                    results[r["index"]] = r
                    flush()
            finally:
                stream.close()  # on an interrupt: terminate the workers before returning
                _remove_empty(made)  # what failed jobs left: a failed job leaves no trace
    seconds = time.perf_counter() - t0
    counts = {s: sum(1 for r in results if r["status"] == s) for s in ("ok", "failed", "skipped", "planned")}
    ran = counts["ok"] + counts["failed"]
    summary = {"total": len(results), **counts, "seconds": round(seconds, 3),
               "jobs_per_second": round(ran / seconds, 3) if ran and seconds > 0 else None,
               "max_worker_peak_rss_mb": max((r["worker_peak_rss_mb"] for r in results if "worker_peak_rss_mb" in r),
                                             default=None)}
    # The report states every job's own options too (what the run function was called
    # with), so that a report is enough to run any job again.
    jobs_out = [{**r, "options": todo[r["index"]]["kwargs"]} if "kwargs" not in r else r for r in results]
    return {"mocapfit_version": __version__, "plan": str(plan_path), "options": options,
            "jobs": jobs_out, "summary": summary}
