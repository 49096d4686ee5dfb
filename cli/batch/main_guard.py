"""Refusing a local batch started by a script's unguarded top level.

The local pool's workers start as forkserver/spawn children, which re-import the
caller's ``__main__`` file: unguarded, that import would start the batch again in every
worker, without end. Found before the pool starts, it is one clear error instead.
"""

import ast
import sys
from pathlib import Path

from mocapfit.errors import MocapfitError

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
