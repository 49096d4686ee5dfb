"""Where jobs run: a local process pool, one job per task, or a Dask cluster.

Jobs are independent processes' work, so either executor fits: a pool with one job per
task (the local machine) or a Dask cluster. Both yield results as jobs finish; the
batch puts them back in plan order.
"""

import importlib.util
import os
import signal
import threading
import time

from mocapfit.errors import MocapfitError

from .job_types import JOB_TYPES
from .one_job import one_line, run_job


def worker_init():
    # Ctrl-C is the parent's to handle (it terminates the pool); SIGTERM unwinds the job
    # so that atomic_output removes its temporary file: no stray partial files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _term)


def _preload_modules(jobs):
    mods = {"numpy", "scipy.spatial.transform", "mocapfit.cli.executors", "mocapfit.formats.bvh"}
    for j in jobs:
        mods.add(JOB_TYPES[j["type"]].split(":")[0])
        if any(str(p).lower().endswith((".usd", ".usda", ".usdc", ".usdz")) for p in j["inputs"] + j["outputs"]):
            mods.add("mocapfit.formats.usd")
    found = []
    for m in sorted(mods):
        try:
            if importlib.util.find_spec(m) is not None:
                found.append(m)
        except ImportError:
            pass
    return found


def run_local(jobs, processes, tasks_per_worker=None):
    """Yield results as jobs finish, on a process pool of ``processes`` workers, one job
    per task. ``tasks_per_worker``: restart a worker after that many jobs (None: never);
    workers fork from a server that has already imported mocapfit (POSIX), so a restart
    costs milliseconds."""
    import multiprocessing as mp

    methods = mp.get_all_start_methods()
    ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
    if ctx.get_start_method() == "forkserver":
        ctx.set_forkserver_preload(_preload_modules(jobs))
    pool = ctx.Pool(processes, initializer=worker_init, maxtasksperchild=tasks_per_worker)
    finished = False
    try:
        yield from pool.imap_unordered(run_job, jobs, chunksize=1)
        finished = True
    finally:
        if finished:
            # Every job is done: the workers leave on their own (no signals, nothing to race).
            pool.close()
            pool.join()
        else:
            stop_pool(pool)


def stop_pool(pool, grace=3.0):
    """Interrupted: SIGTERM the workers (a running job unwinds and atomic_output removes
    its temporary file), then SIGKILL whatever is left after ``grace`` seconds. A SIGTERM
    can be lost on a worker idle in the task queue's semaphore wait (CPython checks
    for signals only around the wait), and Pool.join would then wait for ever."""
    first = list(pool._pool)

    def kill_rest():
        for proc in first + list(pool._pool):
            if proc.is_alive():
                proc.kill()

    killer = threading.Timer(grace, kill_rest)
    killer.daemon = True
    killer.start()
    try:
        pool.terminate()
        pool.join()
    finally:
        killer.cancel()


def run_dask(jobs, scheduler):
    """Yield results as jobs finish on the Dask cluster at ``scheduler`` (an address
    like tcp://host:8786, or a ``distributed.Client``); the workers need mocapfit
    installed and the plan's paths visible (a shared file system)."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        from mocapfit.errors import MissingExtraError

        raise MissingExtraError("--scheduler", "distributed", "distributed") from None
    own = not hasattr(scheduler, "submit")
    try:
        client = Client(scheduler, set_as_default=False) if own else scheduler
    except OSError as e:
        raise MocapfitError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    try:
        token = f"{os.getpid()}-{time.time_ns()}"
        futures = client.map(run_job, jobs, pure=False, key=[f"mocapfit-job-{token}-{j['index']}" for j in jobs])
        index_of = {f.key: j for f, j in zip(futures, jobs)}
        # The client is not the default one: as_completed needs its event loop.
        for fut in as_completed(futures, loop=client.loop):
            job = index_of[fut.key]
            try:
                yield fut.result()
            except Exception as e:  # noqa: BLE001 - e.g. the worker died: that job failed
                yield {"index": job["index"], "id": job["id"], "type": job["type"], "inputs": job["inputs"],
                       "outputs": job["outputs"], "status": "failed", "error": one_line(e), "seconds": 0.0}
            fut.release()
    finally:
        if own:
            client.close()
