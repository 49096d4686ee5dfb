"""The ``mocapfit`` command line: thin wrappers over the core and the formats."""

import os as _os
import signal as _signal
import sys as _sys


def _interrupted_early(signum, frame):
    # Nothing has been read or written yet: say so in one line and leave at once (a
    # KeyboardInterrupt here would print a traceback from inside an import).
    _os.write(2, b"mocapfit: interrupted\n")
    _os._exit(130)


def _entry_point():
    """Whether this process is the ``mocapfit`` command (the console script or
    ``python -m mocapfit``), not a program importing the package."""
    argv0 = _sys.argv[0] if _sys.argv else ""
    return _os.path.basename(argv0) in ("mocapfit", "mocapfit.exe") or argv0.endswith(
        _os.path.join("mocapfit", "__main__.py"))


# SIGTERM and Ctrl-C in the first moments of the command (while click, numpy and the
# command's module load, before main() sets its own handlers): exit 130, one line.
if _entry_point():
    for _s in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(_s, _interrupted_early)
