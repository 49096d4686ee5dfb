"""Options and helpers shared by the subcommands."""

import contextlib
import contextvars
import json
import os
import signal
import sys
import threading
import warnings

import click

from mocapfit.errors import MocapfitError
from mocapfit.units import UNITS


def parse_units(text):
    """Metres per file unit from a name in UNITS or a number; None for None."""
    if text is None:
        return None
    key = str(text).strip().lower()
    if key in UNITS:
        return UNITS[key]
    try:
        value = float(key)
    except ValueError:
        raise click.BadParameter(
            f"'{text}' is neither a unit ({', '.join(sorted(set(UNITS)))}) nor metres per unit as a number",
            param_hint="--units",
        ) from None
    from mocapfit.validate import MAX_METERS_PER_UNIT, MIN_METERS_PER_UNIT, meters_per_unit_ok

    if not meters_per_unit_ok(value):
        raise click.BadParameter(f"metres per unit must be a finite number from {MIN_METERS_PER_UNIT:g} to "
                                 f"{MAX_METERS_PER_UNIT:g}, got '{text}'", param_hint="--units")
    return value


class OneLineUsageError(click.UsageError):
    """A refused option value (``message``: click's words for it, "Invalid value for
    '--units': ...") as one line, exit 2, without click's usage and help lines: what the
    command group (``cli.main``) turns every ``click.BadParameter`` into, so that a log or
    a batch shows the one line that says what is wrong."""

    def show(self, file=None):
        click.echo(f"mocapfit: error: {self.message}", err=True, file=file)


class FiniteFloat(click.FloatRange):
    """click's FloatRange that also refuses nan and inf (which pass its comparisons):
    the type of every option that means a finite number (tolerances, windows, rates)."""

    name = "finite float"

    def convert(self, value, param, ctx):
        import math

        rv = super().convert(value, param, ctx)
        if not math.isfinite(rv):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return rv


# The frame rates every motion keeps (validate.MIN_FRAME_TIME..MAX_FRAME_TIME restated:
# validate imports numpy, which --help must not; tests/test_trust_inputs.py holds them equal).
MIN_FPS, MAX_FPS = 0.1, 10000.0


def fps_type():
    """The type of every ``--fps``: a finite rate from MIN_FPS to MAX_FPS."""
    return FiniteFloat(min=MIN_FPS, max=MAX_FPS)


class UnitsType(click.ParamType):
    """``--units``: a unit name or metres per unit, checked by :func:`parse_units`; the
    text is passed on as given (reports say "--units cm")."""

    name = "unit"

    def convert(self, value, param, ctx):
        if value is None:
            return None
        try:
            parse_units(value)
        except click.BadParameter as e:
            self.fail(e.message, param, ctx)
        return value


def scheduler_problem(address):
    """Why ``address`` is not a Dask scheduler address (``[scheme://]host:port``, by
    distributed's own parser), or None when it is one. MissingExtraError without
    ``distributed``."""
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
        from distributed.comm.registry import backends
    except ImportError:
        from mocapfit.errors import MissingExtraError

        raise MissingExtraError("--scheduler", "distributed", "distributed") from None
    try:
        scheme, where = parse_address(str(address))
        if scheme not in backends:
            raise ValueError(f"unknown scheme '{scheme}://' (known: {', '.join(sorted(backends))})")
        if scheme != "inproc":
            _, port = parse_host_port(where)
            if not 0 < int(port) < 65536:
                return f"port {port} is not 1 to 65535"
    except (ValueError, TypeError) as e:
        return f"{' '.join(str(e).split())}; expected e.g. tcp://farm-head:8786"
    return None


class SchedulerAddress(click.ParamType):
    """``--scheduler``: a Dask scheduler's address, ``[PROTOCOL://]HOST:PORT``, checked by
    distributed's own parser before any connection is tried (distributed takes
    "nonsense" for a while, then times out)."""

    name = "address"

    def convert(self, value, param, ctx):
        text = str(value).strip()
        why = scheduler_problem(text)
        if why:
            self.fail(f"'{text[:200]}' is not a Dask scheduler address ({why})", param, ctx)
        return text


class OptionText(click.ParamType):
    """An option's free text (``--sequence``), bounded and without control characters
    (``textinput.check_option_text``)."""

    name = "text"

    def convert(self, value, param, ctx):
        from mocapfit.errors import InputError
        from mocapfit.textinput import check_option_text

        try:
            return check_option_text(str(value), param.opts[0] if param is not None and param.opts else "text")
        except InputError as e:
            self.fail(e.message, param, ctx)


units_option = click.option(
    "--units", "units", default=None, metavar="UNIT", type=UnitsType(),
    help="Length of one file unit: m, cm, mm, in, ft, cmu (CMU's 1/0.45 in), or metres per unit "
         "as a number. BVH files carry no units; without this, the unit is guessed from the body "
         "height (a person is about 1.7 m tall) and the guess is logged.",
)


def load(path, **options):
    from mocapfit.formats import load_motion

    return load_motion(path, **options)


def with_units(motion, metres_per_unit):
    """The motion with ``--units`` applied (the option wins over what the file said)."""
    return motion if metres_per_unit is None else motion.replace(meters_per_unit=metres_per_unit)


def ensure_units(motion, paths, quiet=False):
    """The motion with ``meters_per_unit`` set when any of ``paths`` is USD (a guess
    from the body height, logged unless ``quiet``)."""
    from mocapfit.body import body_height, guess_meters_per_unit
    from mocapfit.formats import USD_EXTENSIONS

    if motion.meters_per_unit is not None or not any(str(p).lower().endswith(USD_EXTENSIONS) for p in paths):
        return motion
    height = body_height(motion)
    mpu, name = guess_meters_per_unit(height)
    if not quiet:
        note(f"units: the input states none; assuming 1 unit = {mpu:g} m ({name}), which makes the body "
            f"{height * mpu:.2f} m tall; pass --units to set it")
    return motion.replace(meters_per_unit=mpu)


@contextlib.contextmanager
def sigterm_interrupts():
    """Treat SIGTERM (a farm's or a build system's cancel) like Ctrl-C inside the
    block: it raises KeyboardInterrupt in the main thread, so atomic writes remove
    their temporary files and a batch terminates its workers rather than orphaning
    them. Only the main thread can set a handler; elsewhere the block runs unchanged.

    The kernel may hand a process's signal to any of its threads (numpy's BLAS pool
    is one). Python then runs the handler only when the main thread next executes
    bytecode, so a main thread blocked in a read (a FIFO, a slow share) would never
    see it. The handler's C side also writes the signal number to a wakeup pipe, from
    any thread; a watcher thread reading that pipe re-sends the signal to the main
    thread itself (again every 50 ms until the handler has run: a copy landing between
    two system calls does not interrupt the next), which interrupts the blocked call.
    The handler raises once: a re-sent copy (or a second Ctrl-C) does not interrupt
    the unwinding."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handled = threading.Event()  # the handler has run in the main thread
    stopping = threading.Event()
    caught = (signal.SIGTERM, signal.SIGINT)

    def _interrupt(signum, frame):
        if not handled.is_set():
            handled.set()
            raise KeyboardInterrupt

    main_id = threading.main_thread().ident
    read_end, write_end = os.pipe()
    os.set_blocking(write_end, False)

    def _watch():
        while True:
            try:
                data = os.read(read_end, 64)
            except OSError:
                return
            if not data:
                return
            signums = set(data) & set(caught)
            # A copy that lands between two system calls of the main thread (not inside
            # one) only marks the signal pending; send again until the handler has run.
            while signums and not handled.is_set() and not stopping.is_set():
                with contextlib.suppress(OSError):
                    signal.pthread_kill(main_id, min(signums))
                handled.wait(0.05)

    old = {signum: signal.signal(signum, _interrupt) for signum in caught}
    old_fd = signal.set_wakeup_fd(write_end, warn_on_full_buffer=False)
    watcher = threading.Thread(target=_watch, name="mocapfit-signals", daemon=True)
    watcher.start()
    try:
        yield
    finally:
        # The watcher stops before the old handlers return: a copy it re-sent after
        # that would meet the default action and kill the process mid-cleanup.
        signal.set_wakeup_fd(old_fd)
        stopping.set()
        os.close(write_end)  # the watcher reads end-of-file and returns
        watcher.join()
        os.close(read_end)
        for signum, handler in old.items():
            signal.signal(signum, handler)


def provenance(options):
    """What a report says of how it was made: the mocapfit version and the job's
    options (paths as given), so that a result can be reproduced."""
    from mocapfit import __version__

    return {"mocapfit_version": __version__,
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in options.items()}}


def strict_json(data):
    """``data`` with every non-finite number (NaN, ±inf: an unmet or unmeasurable value)
    replaced by null, so that the text is JSON every parser reads (Python's default
    writes ``NaN``/``Infinity``, which is not JSON). Where any was replaced, a dict
    gains ``"non_finite"``: the places, e.g. ``["constraints[3].error"]``, saying why."""
    import math

    import numpy as np

    where = []

    def clean(x, at):
        if isinstance(x, np.ndarray):
            x = x.tolist()
        elif isinstance(x, (np.floating, np.integer, np.bool_)):
            x = x.item()
        if isinstance(x, float) and not math.isfinite(x):
            where.append(at or "(value)")
            return None
        if isinstance(x, dict):
            return {k: clean(v, f"{at}.{k}" if at else str(k)) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v, f"{at}[{i}]") for i, v in enumerate(x)]
        return x

    out = clean(data, "")
    if where and isinstance(out, dict):
        out["non_finite"] = where
    return out


def json_text(data, indent=2):
    """Strict JSON text of ``data`` (see :func:`strict_json`)."""
    return json.dumps(strict_json(data), indent=indent, sort_keys=False, allow_nan=False, default=_json_default)


def emit_json(data, path=None, inputs=()):
    """Write a JSON report to ``path``, or to stdout when path is None or '-': as an
    output like any other (``formats.atomic.output_transaction``: refused if it is one
    of ``inputs``, written whole or not at all). Inside a job, ``path`` is the job's
    ``out.temp(report)``, which its transaction has checked."""
    text = json_text(data) + "\n"
    if path in (None, "-"):
        sys.stdout.write(text)
    else:
        from mocapfit.formats.atomic import output_transaction

        with output_transaction([path], inputs) as out, open(out.temp(path), "w", encoding="utf-8",
                                                              newline="\n") as fh:
            fh.write(text)


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def set_quiet(ctx, param, value):
    """Click callback of --quiet (the group's or any command's): log() and progress bars
    print nothing for the rest of this invocation; errors are still printed. Kept on the
    root context, not in a global, so one quiet run in a process does not silence the next."""
    if value:
        ctx.find_root().meta["mocapfit.quiet"] = True
    return value


def is_quiet():
    ctx = click.get_current_context(silent=True)
    return bool(ctx is not None and ctx.find_root().meta.get("mocapfit.quiet"))


quiet_option = click.option(
    "-q", "--quiet", is_flag=True, expose_value=False, is_eager=True, callback=set_quiet,
    help="Print no log or progress on stderr (errors still are).",
)


def show_warning_line(message, category, filename, lineno, file=None, line=None):
    """``warnings.showwarning`` for the command line: a Python warning (a reader's note on
    a file: joints it scales, edited channel values, a newer format) as one ``warning: …``
    log line, not Python's two naming our source file and line."""
    log(f"warning: {message}")


@contextlib.contextmanager
def logged_warnings():
    """Python warnings issued inside shown by ``show_warning_line`` (and Python's own way
    again after)."""
    with warnings.catch_warnings():
        warnings.showwarning = show_warning_line
        yield


def log(message):
    """Progress and summaries go to stderr; stdout is for data. A live progress bar is
    cleared first and redrawn after, so the two never tangle."""
    if is_quiet():
        return
    bar = Progress.current
    if bar is not None:
        bar.clear()
    click.echo(message, err=True)
    if bar is not None:
        bar.draw()


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal (and not
    --quiet): a pipe or a log file gets the log lines and nothing else.

        with Progress(total, "stitch") as bar:
            bar.advance(what="level 2")
    """

    current = None  # the bar on screen, so log() can print above it
    WIDTH = 30

    def __init__(self, total, label, stream=None):
        self.total = max(int(total), 1)
        self.label = label
        self.done = 0
        self.what = ""
        self.stream = sys.stderr if stream is None else stream
        self.shown = not is_quiet() and _isatty(self.stream)

    def __enter__(self):
        if self.shown:
            Progress.current = self
            self.draw()
        return self

    def __exit__(self, *exc):
        if self.shown:
            self.clear()
            Progress.current = None
        return False

    def advance(self, steps=1, what=None):
        self.done = min(self.done + steps, self.total)
        if what is not None:
            self.what = what
        self.draw()

    def set(self, done, what=None):
        self.done = min(max(int(done), 0), self.total)
        if what is not None:
            self.what = what
        self.draw()

    def draw(self):
        if not self.shown:
            return
        filled = int(self.WIDTH * self.done / self.total)
        line = f"{self.label} [{'#' * filled}{'-' * (self.WIDTH - filled)}] {self.done}/{self.total} {self.what}"
        self.stream.write("\r" + line[: _columns() - 1] + "\x1b[K")
        self.stream.flush()

    def clear(self):
        if self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()


def _isatty(stream):
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def _columns():
    import shutil

    return shutil.get_terminal_size((80, 24)).columns


def level_line(level):
    """One log line for a fitter level record (``FitResult.levels`` entries)."""
    return (f"level {level['level']}: {level['frames_per_knot']:g} frames/knot, {level['samples']} samples, "
            f"max error {level['max_error']:.4g} units ({level['max_error_pct_height']:.3f}% of body height), "
            f"{level['seconds']:.3f} s")


def level_logger(quiet=False, bar=None):
    """The fitter's ``on_level`` callback that logs each level as it finishes (None when
    quiet), so a long fit shows progress instead of minutes of silence; it also
    advances ``bar`` (a Progress) by one step per level."""
    if quiet:
        return None

    def on_level(level):
        log(level_line(level))
        if bar is not None:
            bar.advance(what=f"level {level['level']} done")

    return on_level


def fail(message):
    raise MocapfitError(message)


output_option = click.option(
    "-o", "--output", "outputs", multiple=True, required=True, type=click.Path(dir_okay=False),
    help="Output motion file; repeat to write several formats (by extension: .bvh, .usda, .usdc, .usdz).",
)


def save_outputs(motion, paths, out, metres_per_unit=None, quiet=False):
    """Write ``motion`` to every path (format by extension) into ``out.temp(path)``;
    ``out`` is the job's ``formats.atomic.Outputs`` (see :func:`job_outputs`), which reads
    them back, renames them all at its end and logs them.

    USD needs metersPerUnit; where neither --units nor the source says it, the unit is
    guessed from the body height and the guess is logged.
    """
    from mocapfit.formats import save_motion

    motion = ensure_units(with_units(motion, metres_per_unit), paths, quiet)
    for p in paths:
        save_motion(motion, out.temp(p), name=p)


# Lines a job's transaction holds until its outputs are written (see note()): one list
# per running job_outputs, per thread (Dask runs jobs side by side in threads).
_NOTES = contextvars.ContextVar("mocapfit.notes", default=None)


def note(message):
    """Log ``message`` when the running job's outputs have been written (at once outside
    a job): what a job assumed (the units guess) must not be printed before a refusal."""
    notes = _NOTES.get()
    if notes is None:
        log(message)
    else:
        notes.append(message)


def have_module(name):
    """Whether the module ``name`` is installed, found without importing it (pxr costs
    0.3 s of a start); the one place the CLI asks, so a test can pretend one is not."""
    import importlib.util

    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


# Output kinds and the extras (what, extra, package, module) their writers need.
_PICTURE_EXTRAS = (("Rendering", "render", "pyvista", "pyvista"), ("Rendering", "render", "pillow", "PIL"))
_EXTRAS = {".png": _PICTURE_EXTRAS, ".gif": _PICTURE_EXTRAS,
           ".mp4": (*_PICTURE_EXTRAS, ("MP4 output", "mp4", "imageio-ffmpeg", "imageio_ffmpeg"))}
_USD_EXTRA = ("USD support", "usd", "usd-core", "pxr")


def check_extras(motion_paths=(), pictures=()):
    """MissingExtraError before any work when a motion file of ``motion_paths`` (read or
    written) is USD and usd-core is missing, or a picture of ``pictures`` (.png, .gif,
    .mp4) needs pyvista, Pillow or imageio-ffmpeg and it is missing."""
    from mocapfit.errors import MissingExtraError

    usd = (".usd", ".usda", ".usdc", ".usdz")  # formats.USD_EXTENSIONS (formats imports numpy)
    needed = [_USD_EXTRA] if any(str(p).lower().endswith(usd) for p in motion_paths if p) else []
    for p in pictures:
        if p not in (None, "-"):
            needed += _EXTRAS.get(os.path.splitext(str(p))[1].lower(), ())
    for what, extra, package, module in needed:
        if not have_module(module):
            raise MissingExtraError(what, extra, package)


@contextlib.contextmanager
def job_outputs(outputs=(), report=None, thumbnail=None, inputs=(), quiet=False):
    """All files a job writes, as one transaction (``formats.atomic.output_transaction``):
    checked before any work (folders, names, not an input, motion file types, the extras
    their writers and the inputs' readers need), written to temporaries, read back,
    renamed together at the end and then logged (after the job's :func:`note` lines); on
    failure none exists and nothing is logged. Yields the ``Outputs``; ``report`` '-'
    means stdout (not a file)."""
    from mocapfit.formats.atomic import output_transaction
    from mocapfit.formats.io import check_motion_paths, verify_written

    check_motion_paths(outputs)
    check_extras([*outputs, *inputs], [thumbnail])
    paths = [*outputs, report, thumbnail]
    notes = []
    token = _NOTES.set(notes)
    try:
        with output_transaction(paths, inputs, verify=verify_written) as out:
            yield out
    finally:
        _NOTES.reset(token)
    for line in notes:
        log(line)
    if not quiet:
        for p in paths:
            if p not in (None, "-"):
                log(f"wrote {p}")
