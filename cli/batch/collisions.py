"""Two jobs of a plan writing one file, or a job reading what another writes.

The jobs of a plan run in any order, at once: two writing one file would race, and a
job reading another's output would read it half-written or not yet there. Files are
compared by real path (and inode where they exist: ``formats.atomic.file_keys``), so
``x/../a.bvh``, a symlink and a hard link of ``a.bvh`` are all ``a.bvh``.
"""

from mocapfit.errors import InputError
from mocapfit.formats.atomic import file_keys


def claim_outputs(writers, writes, label, where):
    """Record the files one job writes (``writes``) in ``writers`` (file key -> the
    job's label, "jobs[E] #K"); InputError at ``where`` if the job names one twice or
    an earlier job of the plan writes it."""
    mine = set()
    for w in writes:
        keys = file_keys(w)
        if mine.intersection(keys):
            raise InputError(f"'{w}' is named twice as an output of one job", *where)
        other = next((writers[x] for x in keys if x in writers), None)
        if other is not None:
            raise InputError(f"'{w}' is written by two jobs (also {other})", *where)
        mine.update(keys)
    for w in writes:
        for x in file_keys(w):
            writers[x] = label


def check_reads(jobs, writers, plan_path):
    """Refuse a job that reads a file a job of the plan writes (its own output
    included), once every job's outputs are in ``writers``; takes the jobs' "_reads"
    and "_label" planning keys out of them."""
    # Jobs run in any order, at once: one that reads another's output would race it.
    for j in jobs:
        label = j.pop("_label", None)
        for r in j.pop("_reads", ()):
            other = next((writers[x] for x in file_keys(r) if x in writers), None)
            if other is None:
                continue
            if other == label:
                raise InputError(f"writes its own input '{r}': refusing to overwrite it", plan_path, None,
                                 f"jobs[{j['entry']}]")
            raise InputError(f"reads '{r}', which {other} writes: the jobs of a plan run in any "
                             "order, so run the jobs that use outputs in a later plan",
                             plan_path, None, f"jobs[{j['entry']}]")


def check_batch_output(path, jobs, option="--report"):
    """InputError naming ``path`` (a file the batch itself writes: its ``--report``) when
    a job of the plan writes it too: the two would race. (That it is no file a job or
    the plan reads, the batch's output transaction checks: ``formats.atomic.Outputs``.)"""
    mine = set(file_keys(path))
    for j in jobs:
        for w in j["outputs"]:
            if mine.intersection(file_keys(w)):
                raise InputError(f"{option}: is also an output of job {j['index']} ({j['id']}): refusing to write "
                                 "it twice", path)
