"""The ``mocapfit`` click group. Subcommands live one per module and load lazily,
so ``mocapfit info`` never pays for importing pxr or pyvista."""

import importlib
import sys

import click

from mocapfit import __version__
from mocapfit.errors import MocapfitError

from .common import OneLineUsageError, quiet_option, sigterm_interrupts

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
            return super().invoke(ctx)
        except click.BadParameter as e:
            # A refused value (click's own types too: --levels 0, a missing -o) is one line,
            # as every other refusal is; still a usage error, exit 2.
            raise OneLineUsageError(e.format_message()) from None
        except MocapfitError as e:
            # One line, no traceback: bad input and failed jobs exit 1.
            click.echo(f"mocapfit: error: {e}", err=True)
            ctx.exit(1)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="mocapfit")
@quiet_option
def cli():
    """Fit, stitch, retarget and convert motion capture (BVH and USD).

    Exit codes: 0 ok, 1 bad input or failed job, 2 usage error.
    """


def main(argv=None):
    """The console entry point. Ctrl-C and SIGTERM print one line and exit 130."""
    try:
        with sigterm_interrupts():
            # standalone_mode=False: click would turn Ctrl-C into "Aborted!" and exit 1.
            code = cli.main(args=argv, prog_name="mocapfit", standalone_mode=False)
    except (KeyboardInterrupt, click.exceptions.Abort):
        click.echo("mocapfit: interrupted", err=True)
        sys.exit(130)
    except click.exceptions.ClickException as e:
        e.show()
        sys.exit(e.exit_code)
    sys.exit(code if isinstance(code, int) else 0)
