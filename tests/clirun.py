"""The CLI run in process, and the one-line refusal check, shared by the trust tests."""

from click.testing import CliRunner

from mocapfit.cli.main import cli


def mocapfit(*args):
    """(exit code, stdout, stderr) of ``mocapfit ARGS`` run in process; a traceback (an
    exception other than the exit) fails the test."""
    r = CliRunner().invoke(cli, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    return r.exit_code, r.stdout, r.stderr


def one_line(result, code, *words):
    """One stderr line (no traceback) holding ``words``, exit ``code``; returns it."""
    got, _, err = result
    assert got == code, err
    assert err.count("\n") == 1 and err.startswith("mocapfit: error: ") and "Traceback" not in err, err
    for w in words:
        assert w in err, err
    return err
