"""SIGTERM and Ctrl-C at the command's first moments and during the lazy ``import pxr``:
exit 130, one line, no output, no temporary. The moment is an event, not a delay: with
PYTHONPROFILEIMPORTTIME the interpreter prints a line on stderr as each module finishes
loading, and the signal is sent when the line of a chosen module arrives."""

import os
import signal
import subprocess
import sys

import pytest

from conftest import FIXTURES

WALK = FIXTURES / "cmu_02_01_walk_mb_bartekk.bvh"


def signalled_at(module, signum, args, cwd):
    """Run ``mocapfit ARGS``, send ``signum`` once ``module`` has loaded; (exit code,
    stdout, stderr without the import-time lines, whether the signal was sent)."""
    proc = subprocess.Popen([sys.executable, "-m", "mocapfit", *map(str, args)], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env={**os.environ, "PYTHONPROFILEIMPORTTIME": "1"})
    sent, lines = False, []
    for line in proc.stderr:
        if line.startswith(b"import time:"):
            if not sent and line.rstrip().split(b"|")[-1].strip() == module.encode():
                proc.send_signal(signum)
                sent = True
        else:
            lines.append(line)
    out = proc.stdout.read()
    proc.wait()
    return proc.returncode, out.decode(), b"".join(lines).decode(), sent


@pytest.mark.parametrize("module,signum", [("mocapfit.cli", signal.SIGINT), ("click.core", signal.SIGTERM)])
def test_a_signal_while_the_command_loads_is_one_line_and_exit_130(tmp_path, module, signum):
    # Before, Ctrl-C here printed a KeyboardInterrupt traceback from inside an import.
    code, out, err, sent = signalled_at(module, signum, ["convert", WALK, "out.bvh"], tmp_path)
    assert sent and code == 130 and out == "" and err == "mocapfit: interrupted\n", (code, err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("module,signum", [("pxr.Kind", signal.SIGTERM), ("pxr.Tf", signal.SIGINT)])
def test_a_signal_during_import_pxr_is_not_swallowed(tmp_path, module, signum):
    # pxr's C++ module initialisation caught the KeyboardInterrupt (printing it as a
    # warning) and the conversion ran on to exit 0 with its output written.
    pytest.importorskip("pxr")
    code, out, err, sent = signalled_at(module, signum, ["convert", WALK, "out.usda"], tmp_path)
    lines = err.splitlines()
    assert sent and code == 130 and out == "" and lines[-1] == "mocapfit: interrupted", (code, err)
    # The units guess is said once the outputs are written (cli.common.note): not here.
    assert len(lines) == 1
    assert list(tmp_path.iterdir()) == []
