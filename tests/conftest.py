import contextlib
import os
import signal
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
CORPUS = Path(os.environ.get("MOCAPFIT_CORPUS", ROOT.parent / "shared" / "corpus"))


def corpus_files(sub, pattern="*"):
    """Files of ../shared/corpus/SUB, or [] where the corpus is absent."""
    d = CORPUS / sub
    return sorted(d.glob(pattern)) if d.is_dir() else []


def need_corpus():
    if not CORPUS.is_dir():
        pytest.skip("../shared/corpus is absent (a user's clone); corpus-wide test skipped")


@pytest.fixture
def fixture_path():
    return lambda name: FIXTURES / name


@contextlib.contextmanager
def time_limit(seconds):
    """Fail (TimeoutError) instead of hanging when the block runs over ``seconds``: a
    hang guard for the fuzz cases, not a speed assertion. Main thread only (SIGALRM)."""
    def fire(signum, frame):
        raise TimeoutError(f"ran over {seconds} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def pytest_configure(config):
    """With pytest-xdist's -n, let idle workers steal queued tests (``--dist worksteal``)
    instead of the default ``load``'s fixed shares: the suite has a few long tests (the
    fuzzers, the docs' batch examples) that otherwise leave one worker waiting at the
    end (2:12 -> 2:04 on 2 idle cores). Without xdist, or with --dist given, nothing
    changes."""
    if getattr(config.option, "numprocesses", None) and getattr(config.option, "dist", None) == "load":
        config.option.dist = "worksteal"
