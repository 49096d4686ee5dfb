"""``mocapfit batch``: many convert/fit/stitch/retarget/render jobs from one plan."""

import contextlib
import logging
import sys

import click

from mocapfit.cli.common import Progress, SchedulerAddress, emit_json, json_text, log, quiet_option

from .collisions import check_batch_output
from .executors import dask_client, stop_pool, worker_init  # (for cli/index.py)
from .jobs import run_batch
from .plans import job_reads


def _line(r):
    outs = ", ".join(r["outputs"]) or "-"
    if r["status"] == "failed":
        return f"failed  {r['id']}: {r['error']}"
    if r["status"] == "planned":
        return f"would run  {r['id']} -> {outs}"
    if r["status"] == "skipped":
        return f"skipped {r['id']} (outputs exist: {outs})"
    return f"ok      {r['id']} -> {outs} ({r['seconds']:.2f} s)"


@contextlib.contextmanager
def _quiet_distributed():
    """distributed logs every connection at INFO to stderr; a batch user wants the
    progress and the failures, so only its warnings and errors pass while we run."""
    loggers = [logging.getLogger(n) for n in ("distributed", "dask")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(lg.getEffectiveLevel(), logging.WARNING))
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


@click.command()
@click.argument("plan", type=click.Path(dir_okay=False, allow_dash=True))
@click.option("--jobs", "-j", "processes", type=click.IntRange(min=1), default=None,
              help="Worker processes on this machine (default: the CPU count).")
@click.option("--scheduler", default=None, metavar="ADDRESS", type=SchedulerAddress(),
              help="Run the jobs on a Dask cluster (e.g. tcp://farm-head:8786) instead of local processes; "
                   "needs mocapfit[distributed] and the plan's paths visible to the workers.")
@click.option("--skip-existing", is_flag=True, help="Skip jobs whose outputs all exist (resume a run).")
@click.option("--dry-run", is_flag=True, help="List the jobs that would run; run nothing.")
@click.option("--json", "as_json", is_flag=True,
              help="One JSON line per job on stdout (plan order), then a summary line.")
@click.option("--report", "report_path", default=None, type=click.Path(dir_okay=False),
              help="Write the whole batch report (version, options, every job, summary) as JSON.")
@click.option("--tasks-per-worker", type=click.IntRange(min=1), default=None,
              help="Restart a local worker after this many jobs (default: never; memory per job is "
                   "bounded either way, one job per task).")
@quiet_option
@click.option("--verbose", "-v", is_flag=True,
              help="Also print each job's own log lines (units guessed, fit levels, ...) to stderr, "
                   "after its result; they are always in the JSON lines and the --report file.")
@click.pass_context
def batch(ctx, plan, processes, scheduler, skip_existing, dry_run, as_json, report_path, tasks_per_worker,
          verbose):
    """Run the jobs described in PLAN (.json or .toml; - for JSON on stdin).

    Each plan entry has a "type" (convert, fit, stitch, retarget, render, diff), an
    "input" path or glob (stitch: "clips", a list of paths or of lists), an "output"
    template such as "out/{stem}.usda" and the command's options. A failed job does not
    stop the others; the exit code is 1 if any job failed.
    """
    state = {"bar": None}

    def on_plan(total):
        if total and not dry_run:
            state["bar"] = Progress(total, "batch").__enter__()

    def on_result(r):
        bar = state["bar"]
        if bar is not None:
            bar.clear()  # the job's lines print where the bar was; it is drawn again below them
        if as_json:
            sys.stdout.write(json_text(r, indent=None) + "\n")
            sys.stdout.flush()
        else:
            click.echo(_line(r))
        if verbose:
            for line in r.get("log", ()):
                log(f"  [{r['index']}] {line}")
        if r["status"] == "failed":
            log(f"mocapfit: job {r['index']} {r['id']}: {r['error']}")
        if bar is not None:
            bar.advance(what=r["status"])

    with contextlib.ExitStack() as stack:
        def on_jobs(todo):
            # The report is an output like any job's: refused before any job runs if it
            # is the plan, a file a job reads or writes; written whole at the end, or not.
            if report_path not in (None, "-"):
                from mocapfit.formats.atomic import output_transaction

                check_batch_output(report_path, todo)
                reads = [f for j in todo for f in job_reads(j["inputs"], j["kwargs"])]
                state["out"] = stack.enter_context(output_transaction([report_path], inputs=[plan, *reads]))

        with _quiet_distributed() if scheduler else contextlib.nullcontext():
            report = run_batch(plan, jobs=processes, scheduler=scheduler, skip_existing=skip_existing,
                               dry_run=dry_run, on_result=on_result, on_plan=on_plan,
                               tasks_per_worker=tasks_per_worker, on_jobs=on_jobs)
        if state["bar"] is not None:
            state["bar"].__exit__(None, None, None)
        s = report["summary"]
        if as_json:
            sys.stdout.write(json_text({"summary": s, "mocapfit_version": report["mocapfit_version"],
                                        "options": report["options"]}, indent=None) + "\n")
        if report_path:
            emit_json(report, state["out"].temp(report_path) if state.get("out") else report_path)
    where = f"scheduler {scheduler}" if scheduler else f"--jobs {report['options']['jobs']}"
    rate = f", {s['jobs_per_second']:g} jobs/s" if s["jobs_per_second"] else ""
    log(f"mocapfit {report['mocapfit_version']} batch {plan} ({where}): {s['total']} jobs, {s['ok']} ok, "
        f"{s['failed']} failed, {s['skipped']} skipped" + (f", {s['planned']} planned" if dry_run else "")
        + f" in {s['seconds']:g} s{rate}")
    ctx.exit(1 if s["failed"] else 0)
