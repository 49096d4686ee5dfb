"""Where jobs run: a local process pool, one job per task, or a Dask cluster.

Jobs are independent processes' work, so either executor fits: a pool with one job per
task (the local machine) or a Dask cluster. Both yield results as jobs finish; the
batch puts them back in plan order.
"""

import importlib.util
import os
import select
import signal
import sys
import threading
import time
import warnings

from mocapfit.cli.common import scheduler_problem, show_warning_line
from mocapfit.errors import MocapfitError

from .job_types import JOB_TYPES
from .one_job import one_line, run_job


def worker_init(parent_pid=None):
    """A pool worker's start: Ctrl-C is the parent's to handle (it terminates the pool);
    SIGTERM unwinds the job so that atomic_output removes its temporary file (no stray
    partial files); the worker ends when ``parent_pid`` (the batch or index process; the
    pool's parent by default) does (:func:`_die_with_parent`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _term)
    # A worker's own warnings (an index reading a file) as the command line shows them;
    # a batch job's are its log's lines (``one_job.run_job``, on every executor).
    warnings.showwarning = show_warning_line
    _die_with_parent(parent_pid or os.getppid())


PARENT_POLL_SECONDS = 0.2  # how often a worker without pidfd_open looks for its parent
_UNWIND_SECONDS = 2.0  # a job's time to unwind after its parent is gone, then the worker leaves


def _die_with_parent(parent):
    """A worker outlives no parent: killed (SIGKILL even), the parent takes no more
    results, and a job running on would write outputs nobody asked for any more. When
    ``parent`` ends the worker gets SIGTERM (its job unwinds), and ends anyway
    ``_UNWIND_SECONDS`` later. The pool's workers are forked by the forkserver, which
    lives as long as they do, so the kernel's parent-death signal (PR_SET_PDEATHSIG, set
    on Linux for a pool started without the forkserver) is not enough: a watchdog thread
    waits on a pidfd of ``parent`` (Linux 5.3+; else it polls)."""
    direct = parent == os.getppid()
    if sys.platform.startswith("linux") and direct:
        try:
            import ctypes

            pr_set_pdeathsig = 1
            ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    try:
        pidfd = os.pidfd_open(parent)
    except (AttributeError, OSError):
        pidfd = None

    def gone():
        if pidfd is not None:  # readable once the parent has ended (a zombie too)
            return bool(select.select([pidfd], [], [])[0])
        time.sleep(PARENT_POLL_SECONDS)
        if direct and os.getppid() != parent:
            return True
        try:
            os.kill(parent, 0)
        except ProcessLookupError:
            return True
        except PermissionError:  # another user's process has the pid: still there
            pass
        return False

    def watch():
        while not gone():
            pass
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(_UNWIND_SECONDS)
        os._exit(1)

    threading.Thread(target=watch, name="mocapfit-parent-watch", daemon=True).start()


def _preload_modules(jobs):
    mods = {"numpy", "scipy.spatial.transform", "mocapfit.cli.batch.executors", "mocapfit.formats.bvh"}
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
    pool = ctx.Pool(processes, initializer=worker_init, initargs=(os.getpid(),), maxtasksperchild=tasks_per_worker)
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


def dask_client(scheduler):
    """(client, own) for ``scheduler``: a ``distributed.Client`` as it is (own False), or
    an address, checked before any connection (a mistyped one would be a 60 s wait and
    a TimeoutError) and connected to (own True). One-line MocapfitError for a missing
    ``distributed``, an address that is not ``[scheme://]host:port`` or one that does
    not answer."""
    if hasattr(scheduler, "submit"):
        return scheduler, False
    address = scheduler_address(scheduler)
    from distributed import Client

    try:
        return Client(address, set_as_default=False), True
    except (OSError, TimeoutError, ValueError) as e:
        raise MocapfitError(f"--scheduler {address}: cannot connect ({' '.join(str(e).split())})") from None


def scheduler_address(scheduler):
    """``scheduler`` as a checked Dask address, else one-line MocapfitError."""
    address = str(scheduler)
    why = scheduler_problem(address)
    if why:
        raise MocapfitError(f"--scheduler {address}: not a Dask scheduler address ({why})")
    return address


def run_dask(jobs, scheduler):
    """Yield results as jobs finish on the Dask cluster at ``scheduler`` (an address
    like tcp://host:8786, or a ``distributed.Client``); the workers need mocapfit
    installed and the plan's paths visible (a shared file system)."""
    client, own = dask_client(scheduler)
    from distributed import as_completed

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
