"""The ``mocapfit`` click group. Subcommands live one per module and load lazily,
so ``mocapfit info`` never pays for importing pxr or pyvista."""

import contextlib
import importlib
import signal
import sys
import threading

import click

from mocapfit import __version__
from mocapfit.errors import MocapfitError

from .common import OneLineUsageError, logged_warnings, quiet_option, sigterm_interrupts

# name -> ("module:function", one-line help). A command's module is imported only when
# it runs; `mocapfit --help` lists these lines instead of importing every module (which
# would load numpy and scipy to print a menu).
COMMANDS = {
    "info": ("mocapfit.cli.info:info", "Joints, frames, frame rate, channels, up axis, body height."),
    "convert": ("mocapfit.cli.convert:convert", "Convert between BVH and USD (.usda, .usdc, .usdz)."),
    "render": ("mocapfit.cli.render:render", "Filmstrip PNGs, overlays and GIF/MP4 animations."),
    "diff": ("mocapfit.cli.diff:diff", "Compare two motions: exit 0 within tolerance, 1 if not, 2 bad input."),
    "batch": ("mocapfit.cli.batch:batch", "Run many jobs from a plan, locally or on a Dask cluster."),
    "stitch": ("mocapfit.cli.stitch:stitch", "Join clips into one motion with natural transitions."),
    "fit": ("mocapfit.cli.fit:fit", "Warp a clip so that constraints (pinned hands, feet) hold."),
    "retarget": ("mocapfit.cli.retarget:retarget", "Carry a motion onto a differently built skeleton."),
    "index": ("mocapfit.cli.index:index", "Index a motion library: clips, tags, candidate transitions."),
    "library": ("mocapfit.cli.library:library", "List a library's clips, transitions and statistics."),
}


class _Interrupted(BaseException):
    """Ctrl-C or SIGTERM on its way from a command to :func:`main`."""


class LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module, attr = COMMANDS[name][0].split(":")
        return getattr(importlib.import_module(module), attr)

    def format_commands(self, ctx, formatter):
        with formatter.section("Commands"):
            formatter.write_dl([(name, COMMANDS[name][1]) for name in self.list_commands(ctx)])

    def invoke(self, ctx):
        try:
            with logged_warnings():
                return super().invoke(ctx)
        except KeyboardInterrupt:
            # Past click's own handler, which would print an empty line first.
            raise _Interrupted from None
        except click.BadParameter as e:
            # A refused value (click's own types too: --levels 0, a missing -o) is one line,
            # as every other refusal is; still a usage error, exit 2.
            raise OneLineUsageError(e.format_message()) from None
        except MocapfitError as e:
            # One line, no traceback: bad input and failed jobs exit 1.
            click.echo(f"mocapfit: error: {e}", err=True)
            ctx.exit(1)
        except Exception as e:
            sqlite3 = sys.modules.get("sqlite3")
            if sqlite3 is None or not isinstance(e, sqlite3.Error):
                raise
            # A library query outside Library's connection (which names the file itself).
            click.echo(f"mocapfit: error: library error ({' '.join(str(e).split())})", err=True)
            ctx.exit(1)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="mocapfit")
@quiet_option
def cli():
    """Fit, stitch, retarget and convert motion capture (BVH and USD).

    Exit codes: 0 ok, 1 bad input or failed job, 2 usage error.
    """


class _DeferSignalsInImports:
    """A ``sys.meta_path`` finder that loads the packages whose C++ initialisation calls
    back into Python (pxr: Tf's module post-processing and plugin registration, vtk) with
    SIGTERM and Ctrl-C held, then delivers a held one as soon as the import returns.
    Raised inside that initialisation, the KeyboardInterrupt would be caught and printed
    by the C++ side (and the command would run on to exit 0)."""

    PACKAGES = ("pxr", "vtkmodules")

    def find_spec(self, fullname, path=None, target=None):
        if fullname.partition(".")[0] not in self.PACKAGES:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                if spec.loader is not None:
                    spec.loader = _HeldLoader(spec.loader)
                return spec
        return None


class _HeldLoader:
    """A loader running another's ``create_module`` and ``exec_module`` with signals held."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):
        return getattr(self._loader, name)

    def create_module(self, spec):
        with _signals_held():
            return self._loader.create_module(spec)

    def exec_module(self, module):
        with _signals_held():
            self._loader.exec_module(module)


_held = {"depth": 0, "saved": {}, "pending": []}


@contextlib.contextmanager
def _signals_held():
    """SIGINT and SIGTERM noted, not acted on, inside the block (nested blocks: the
    outermost one); on leaving it the first one noted goes to the handler that was set
    (the KeyboardInterrupt of ``sigterm_interrupts``). Main thread only."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _held["depth"] == 0:
        _held["saved"] = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        for s in _held["saved"]:
            signal.signal(s, lambda signum, frame: _held["pending"].append(signum))
    _held["depth"] += 1
    try:
        yield
    finally:
        _held["depth"] -= 1
        if _held["depth"] == 0:
            for s, handler in _held["saved"].items():
                signal.signal(s, handler)
            if _held["pending"]:
                signum = _held["pending"][0]
                _held["pending"].clear()
                handler = _held["saved"][signum]
                if callable(handler):
                    handler(signum, None)
                elif handler == signal.SIG_DFL:
                    signal.raise_signal(signum)


def main(argv=None):
    """The console entry point. Ctrl-C and SIGTERM print one line and exit 130."""
    if not any(isinstance(f, _DeferSignalsInImports) for f in sys.meta_path):
        sys.meta_path.insert(0, _DeferSignalsInImports())
    try:
        with sigterm_interrupts():
            # standalone_mode=False: click would turn Ctrl-C into "Aborted!" and exit 1.
            code = cli.main(args=argv, prog_name="mocapfit", standalone_mode=False)
    except (KeyboardInterrupt, _Interrupted, click.exceptions.Abort):
        click.echo("mocapfit: interrupted", err=True)
        sys.exit(130)
    except click.exceptions.UsageError as e:
        # One line, as every refusal is (an unknown option, a missing argument), with
        # where to look: click's usage block would make it four.
        if isinstance(e, OneLineUsageError):
            e.show()
        else:
            where = e.ctx.command_path if e.ctx is not None else "mocapfit"
            click.echo(f"mocapfit: error: {e.format_message()} (see '{where} --help')", err=True)
        sys.exit(e.exit_code)
    except click.exceptions.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    sys.exit(code if isinstance(code, int) else 0)
