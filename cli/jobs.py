"""The batch job runner behind ``mocapfit batch``: plans, jobs, local and Dask executors.

A plan (JSON or TOML) lists entries; each entry expands to jobs::

    {"defaults": {"units": "cm"},
     "jobs": [
       {"type": "convert", "input": "clips/*.bvh", "output": "out/{stem}.usda"},
       {"type": "stitch", "clips": [["walk.bvh", "run.bvh"]], "output": "out/{stems}.bvh",
        "report": "out/{stems}.json"}]}

A job is a plain dict (picklable and JSON-ready) naming the same ``run_<command>``
function the CLI command calls, with its keyword arguments. ``run_job`` runs one job
and never raises: a failure becomes ``{"status": "failed", "error": "<one line>"}`` and
the outputs the job wrote (atomically, so always whole files) are removed, so that
``--skip-existing`` runs it again. Jobs are independent processes' work: a pool with
one job per task (the local machine) or a Dask cluster.
"""

import ast
import contextlib
import glob
import importlib
import importlib.util
import inspect
import io
import itertools
import json
import os
import resource
import signal
import sys
import threading
import time
from pathlib import Path

from mocapfit import __version__
from mocapfit.errors import InputError, MocapfitError

from .common import sigterm_interrupts

# type -> (function, name of its input parameter(s), whether it takes several clips).
# The functions are the ones the CLI commands call; a type whose module is not there
# yet is reported as unavailable when a plan uses it.
JOB_TYPES = {
    "convert": "mocapfit.cli.convert:run_convert",
    "fit": "mocapfit.cli.fit:run_fit",
    "stitch": "mocapfit.cli.stitch:run_stitch",
    "retarget": "mocapfit.cli.retarget:run_retarget",
    "render": "mocapfit.cli.render:run_render",
    "diff": "mocapfit.cli.diff:run_diff",
}
MULTI_INPUT = {"stitch"}
# Types that write nothing: a check, which fails its job when it does not pass.
CHECKS = {"diff"}
# Parameter names, in order of preference, that take the job's input(s) and output(s).
INPUT_PARAMS = ("src", "input", "inputs", "clips", "paths", "a", "file", "path")
OUTPUT_PARAMS = ("dst", "output", "outputs", "out", "output_path")
# Other parameters that name files the job writes (templates like outputs).
WRITTEN_PARAMS = ("report", "thumbnail", "picture", "image", "sheet", "video")
# Parameters that name files the job reads (templates too, relative to the plan).
READ_PARAMS = ("constraints", "to", "map", "map_path", "source_rest", "target_rest", "b")
RESERVED = {"type", "input", "inputs", "clips", "output", "name"}


# ------------------------------------------------------------------------- planning
def load_plan(path):
    """The plan dict from a .json or .toml file ("-": JSON on stdin)."""
    if str(path) == "-":
        text, suffix = sys.stdin.read(), ".json"
    else:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise InputError(e.strerror or str(e), path) from None
        suffix = Path(path).suffix.lower()
    if suffix == ".toml":
        import tomllib

        try:
            plan = tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise InputError(str(e), path) from None
    else:
        try:
            plan = json.loads(text)
        except json.JSONDecodeError as e:
            raise InputError(e.msg, path, e.lineno) from None
    if isinstance(plan, list):
        plan = {"jobs": plan}
    if not isinstance(plan, dict) or not isinstance(plan.get("jobs"), list):
        raise InputError('expected {"jobs": [ ... ]}', path, field="jobs")
    return plan


def _signature(type_, where):
    if type_ not in JOB_TYPES:
        raise InputError(f"unknown job type '{type_}', expected one of {', '.join(JOB_TYPES)}", *where)
    module, attr = JOB_TYPES[type_].split(":")
    try:
        fn = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError):
        raise InputError(f"job type '{type_}' is not available in this mocapfit ({JOB_TYPES[type_]} is missing)",
                         *where) from None
    return fn, inspect.signature(fn)


def _pick(params, names):
    return next((n for n in names if n in params), None)


def _template_vars(inputs, index, type_):
    stems = [Path(p).stem for p in inputs]
    v = {"stem": stems[0] if stems else "", "stems": "_".join(stems), "index": index, "type": type_,
         "name": Path(inputs[0]).name if inputs else "", "ext": Path(inputs[0]).suffix.lstrip(".") if inputs else "",
         "dir": str(Path(inputs[0]).parent) if inputs else ""}
    for k, s in enumerate(stems):
        v[f"stem{k}"] = s
    return v


def _fill(template, variables, where):
    try:
        return str(template).format_map(variables)
    except (KeyError, IndexError, ValueError) as e:
        raise InputError(f"bad template '{template}' ({e}); known: {{{'}, {'.join(sorted(variables))}}}",
                         *where) from None


def _resolve(base, p):
    p = Path(os.path.expanduser(str(p)))
    return str(p if p.is_absolute() else base / p)


def expand_plan(plan, plan_path):
    """Jobs (dicts) of a plan, in plan order. Relative paths are relative to the plan's
    folder (the working folder for a plan on stdin). Raises InputError naming the entry
    for an unknown type or option, a missing output, a bad template or two jobs writing
    the same file. An input glob matching nothing becomes one failed job."""
    base = Path.cwd() if str(plan_path) == "-" else Path(plan_path).resolve().parent
    defaults = plan.get("defaults", {}) or {}
    jobs, written = [], {}
    for e, entry in enumerate(plan["jobs"]):
        where = (plan_path, None, f"jobs[{e}]")
        if not isinstance(entry, dict) or "type" not in entry:
            raise InputError('each job needs a "type"', *where)
        type_ = entry["type"]
        fn, sig = _signature(type_, where)
        params = sig.parameters
        in_param = _pick(params, INPUT_PARAMS)
        out_param = _pick(params, OUTPUT_PARAMS)
        if in_param is None or (out_param is None and type_ not in CHECKS):
            raise InputError(f"job type '{type_}' has no input/output parameter in {JOB_TYPES[type_]}", *where)
        if type_ in CHECKS and "output" in entry:
            raise InputError(f'a {type_} job writes no file: drop "output"', *where)
        if "output" not in entry and type_ not in CHECKS:
            raise InputError('needs "output" (a path template such as "out/{stem}.bvh")', *where)
        options = {k: v for k, v in defaults.items() if k in params and k not in RESERVED}
        for k, v in entry.items():
            if k in RESERVED:
                continue
            if k not in params or k in (in_param, out_param):
                allowed = sorted(set(params) - {in_param, out_param})
                raise InputError(f"unknown option '{k}' for {type_} (options: {', '.join(allowed)})", *where)
            options[k] = v
        # Input groups: one job per file (globs expanded, sorted), or per clip list.
        if type_ in MULTI_INPUT:
            groups = entry.get("clips", entry.get("inputs", entry.get("input")))
            if not isinstance(groups, list) or not groups:
                raise InputError('needs "clips": a list of clip paths, or a list of such lists', *where)
            if all(isinstance(g, str) for g in groups):
                groups = [groups]
            groups = [[_resolve(base, p) for p in g] for g in groups]
        else:
            pats = entry.get("input", entry.get("inputs"))
            if pats is None:
                raise InputError('needs "input": a path or glob (or a list of them)', *where)
            groups = []
            for pat in [pats] if isinstance(pats, str) else pats:
                full = _resolve(base, pat)
                if glob.has_magic(full):
                    hits = sorted(glob.glob(full))
                    if not hits:
                        jobs.append({"index": len(jobs), "entry": e, "id": f"{type_}:{pat}", "type": type_,
                                     "inputs": [], "outputs": [], "kwargs": {},
                                     "error": f"{plan_path}: jobs[{e}].input: no file matches '{pat}'"})
                    groups.extend([h] for h in hits)
                else:
                    groups.append([full])
        for k, inputs in enumerate(groups):
            v = _template_vars(inputs, k, type_)
            outs = entry.get("output", [])
            outs = outs if isinstance(outs, list) else [outs]
            outs = [_resolve(base, _fill(t, v, where)) for t in outs]
            kwargs = dict(options)
            writes = list(outs)
            for wp in WRITTEN_PARAMS:
                if wp in kwargs and isinstance(kwargs[wp], str):
                    kwargs[wp] = _resolve(base, _fill(kwargs[wp], v, where))
                    writes.append(kwargs[wp])
            for rp in READ_PARAMS:
                if rp in kwargs and isinstance(kwargs[rp], str) and rp != in_param:
                    kwargs[rp] = _resolve(base, _fill(kwargs[rp], v, where))
            if out_param is not None:
                plural = out_param.endswith("s")
                if not plural and len(outs) != 1:
                    raise InputError(f"{type_} writes one output, got {len(outs)}", *where)
                kwargs[out_param] = outs if plural else outs[0]
            multi_in = in_param.endswith("s") or type_ in MULTI_INPUT
            kwargs[in_param] = inputs if multi_in else inputs[0]
            for w in writes:
                if w in written:
                    raise InputError(f"'{w}' is written by two jobs (also {written[w]})", *where)
                written[w] = f"jobs[{e}] #{k}"
            reads = list(inputs) + [kwargs[rp] for rp in READ_PARAMS if isinstance(kwargs.get(rp), str)]
            jobs.append({"index": len(jobs), "entry": e, "id": f"{type_}:{'+'.join(Path(p).name for p in inputs)}",
                         "type": type_, "inputs": inputs, "outputs": writes, "kwargs": kwargs, "_reads": reads})
    # Jobs run in any order, at once: one that reads another's output would race it.
    for j in jobs:
        for r in j.pop("_reads", ()):
            if r in written:
                raise InputError(f"reads '{r}', which {written[r]} writes: the jobs of a plan run in any "
                                 "order, so run the jobs that use outputs in a later plan",
                                 plan_path, None, f"jobs[{j['entry']}]")
    return jobs


# ------------------------------------------------------------------------- one job
def _stat(p):
    try:
        s = os.stat(p)
        return (s.st_ino, s.st_size, s.st_mtime_ns)
    except FileNotFoundError:
        return None


def _one_line(e):
    text = str(e) if isinstance(e, MocapfitError) else f"internal error: {type(e).__name__}: {e}"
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
    The result's "log" holds the lines the job's command wrote to stderr."""
    t0 = time.perf_counter()
    result = {"index": job["index"], "id": job["id"], "type": job["type"], "inputs": job["inputs"],
              "outputs": job["outputs"]}
    if job.get("error"):
        return {**result, "status": "failed", "error": job["error"], "seconds": 0.0}
    before = {p: _stat(p) for p in job["outputs"]}
    with _captured_stderr() as buf:
        try:
            module, attr = JOB_TYPES[job["type"]].split(":")
            fn = getattr(importlib.import_module(module), attr)
            report = fn(**job["kwargs"])
            result.update(status="ok", metrics=key_metrics(report))
            if job["type"] in CHECKS and isinstance(report, dict) and report.get("within_tolerance") is False:
                # A regression check that does not pass fails its job (and the batch).
                text = f"{report['a']} vs {report['b']}: " + "; ".join(report["summary"].splitlines())
                result.update(status="failed", error=" ".join(text.split()))
        except Exception as e:  # noqa: BLE001 - a job's failure is data, not a crash
            # Outputs this job wrote are whole files (atomic writes) but belong to a failed
            # job: remove them so that the job counts as not done.
            for p, s in before.items():
                if _stat(p) != s:
                    try:
                        os.unlink(p)
                    except OSError:
                        pass
            result.update(status="failed", error=_one_line(e))
    result["seconds"] = round(time.perf_counter() - t0, 4)
    result["log"] = buf.getvalue().splitlines()
    result["worker_rss_mb"] = _rss_mb()
    result["worker_peak_rss_mb"] = max(_peak_rss_mb(), result["worker_rss_mb"] or 0.0)
    result["pid"] = os.getpid()
    result["worker_job"] = next(_jobs_run)
    return result


def outputs_exist(job):
    return bool(job["outputs"]) and all(os.path.exists(p) for p in job["outputs"])


# ------------------------------------------------------------------------- executors
def _worker_init():
    # Ctrl-C is the parent's to handle (it terminates the pool); SIGTERM unwinds the job
    # so that atomic_output removes its temporary file: no stray partial files.
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def _term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _term)


def _preload_modules(jobs):
    mods = {"numpy", "scipy.spatial.transform", "mocapfit.cli.jobs", "mocapfit.formats.bvh"}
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
    pool = ctx.Pool(processes, initializer=_worker_init, maxtasksperchild=tasks_per_worker)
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
            _stop_pool(pool)


def _stop_pool(pool, grace=3.0):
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
                       "outputs": job["outputs"], "status": "failed", "error": _one_line(e), "seconds": 0.0}
            fut.release()
    finally:
        if own:
            client.close()


# ------------------------------------------------------------------------- the batch
GUARD_MESSAGE = ('run_batch() called at the top level of {where}, which every worker process re-imports '
                 '(and would start the batch again, without end): put the call under '
                 'if __name__ == "__main__":')


def _guarded(tree, line):
    """Whether the top-level statement at ``line`` of a module's ``tree`` sits inside an
    ``if`` that tests ``__name__`` (the ``__main__`` guard, in any spelling)."""
    body = tree.body
    while True:
        stmt = next((s for s in body if s.lineno <= line <= (s.end_lineno or s.lineno)), None)
        if stmt is None:
            return False
        if isinstance(stmt, ast.If) and any(isinstance(n, ast.Name) and n.id == "__name__"
                                            for n in ast.walk(stmt.test)):
            return True
        body = [c for field in ("body", "orelse", "finalbody", "handlers") for c in getattr(stmt, field, None) or ()]
        body += [c for case in getattr(stmt, "cases", None) or () for c in case.body]
        if not body:
            return False


def check_main_guard():
    """Refuse (MocapfitError, one line) a local pool started by a script's unguarded top
    level. The pool's workers start as forkserver/spawn children, which re-import the
    caller's ``__main__`` file; unguarded, that import calls run_batch again in every
    worker, which dies and is replaced without end (a hang and a flood of tracebacks)."""
    import multiprocessing as mp

    if getattr(mp.current_process(), "_inheriting", False):
        # We are that re-import, in a worker being born (the check below was fooled).
        raise MocapfitError(GUARD_MESSAGE.format(where="the script that started this worker"))
    main = sys.modules.get("__main__")
    spec_name = getattr(getattr(main, "__spec__", None), "name", None)
    # What multiprocessing.spawn re-imports: a -m module by name (but no package's
    # __main__), else the script by path; nothing for -c, stdin or a REPL.
    if spec_name is not None:
        if spec_name == "__main__" or spec_name.endswith(".__main__"):
            return
    elif getattr(main, "__file__", None) is None:
        return
    frame = sys._getframe(1)
    while frame is not None and not (frame.f_globals is vars(main) and frame.f_code.co_name == "<module>"):
        frame = frame.f_back
    if frame is None:
        return  # called after the script's top level ran (a callback, a thread): no re-import reaches it
    filename, line = frame.f_code.co_filename, frame.f_lineno
    try:
        tree = ast.parse(Path(filename).read_bytes(), filename)
    except (OSError, SyntaxError, ValueError):
        return  # no source to judge by: assume the caller knows
    if not _guarded(tree, line):
        raise MocapfitError(GUARD_MESSAGE.format(where=f"{filename}:{line}"))


def run_batch(plan, jobs=None, scheduler=None, skip_existing=False, dry_run=False, on_result=None,
              on_plan=None, tasks_per_worker=None):
    """Run a plan (a path, "-" or an already loaded dict with ``"_path"``).

    jobs: local worker processes (default: the CPU count); scheduler: a Dask scheduler
    address (the local pool when None). on_result(result): called for each job in plan
    order as soon as it and every job before it are done (for streaming JSON lines);
    on_plan(count): called once the plan is expanded.
    Returns the batch report: version, options, every job's result, a summary.
    From a script, a local run must be under ``if __name__ == "__main__":`` (its
    workers re-import the script); unguarded, it raises MocapfitError at once.
    """
    t0 = time.perf_counter()
    if scheduler is None and not dry_run:
        check_main_guard()
    if isinstance(plan, dict):
        plan_path = plan.get("_path", "-")
        data = plan
    else:
        plan_path, data = str(plan), load_plan(plan)
    todo = expand_plan(data, plan_path)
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

    flush()
    if pending:
        for d in {str(Path(p).parent) for j in pending for p in j["outputs"]}:
            os.makedirs(d, exist_ok=True)
        stream = run_dask(pending, scheduler) if scheduler else run_local(pending, min(processes, len(pending)),
                                                                          tasks_per_worker)
        with sigterm_interrupts():
            try:
                for r in stream:
                    results[r["index"]] = r
                    flush()
            finally:
                stream.close()  # on an interrupt: terminate the workers before returning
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
