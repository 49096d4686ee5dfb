"""The job types of a batch plan, each the run function its CLI command calls.

A job is a plain dict (picklable and JSON-ready) naming its type rather than a
function, with the run function's keyword arguments: a worker process (a local pool's
or a Dask cluster's) resolves the type to the same ``run_<command>`` function the CLI
command calls, so a batch job writes exactly what the command would write.
"""

import importlib

# type -> the run function ("module:function") its CLI command calls. A type whose
# module is not there yet is reported as unavailable when a plan uses it.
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


def run_function(type_):
    """The run function of job type ``type_``, imported where the job runs (the worker
    process), which is why a job names its type and not the function."""
    module, attr = JOB_TYPES[type_].split(":")
    return getattr(importlib.import_module(module), attr)
