"""Docs that run as written: every ```sh and ```python block of README.md and docs/*.md.

Each block is one test, named by file and line of its fence. It runs in a fresh temporary
folder laid out like the clone's top folder (a copy of ``fixtures/`` and ``bench/``, an
empty ``out/``): ``sh`` blocks with ``bash -e``, ``python`` blocks with this interpreter
(the venv's), the venv's ``bin`` first on PATH. It must exit 0, and every file it names
under ``out/`` (or redirects stdout to) must exist and not be empty afterwards.

An HTML comment on the line before a fence steers a block:

- ``<!-- docs-test: skip (REASON) -->``: not run (a server, a cluster, an install);
- ``<!-- docs-test: write NAME -->`` (any language): the block's text is saved as NAME in
  the folder of every block of the same file (a plan the commands use);
- ``<!-- docs-test: pytest -->``: a python block of test functions, run by pytest.

The README's first sh block is CI's set-up pair (``.ci/run`` runs it as is): its
``pip install`` and ``pytest`` commands are left out here, the main job is run.
"""

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN = {"sh", "python"}
FENCE = re.compile(r"^(?P<indent>\s*)```(?P<lang>[\w+-]*)\s*$")
DIRECTIVE = re.compile(r"^\s*<!--\s*docs-test:\s*(?P<kind>[\w-]+)\s*(?P<arg>.*?)\s*-->\s*$")
KINDS = {"skip", "write", "pytest"}
# Files a block writes: paths under out/ (not templates like out/{stem}.bvh), and sh
# redirections of stdout.
OUT_PATH = re.compile(r"(?<![\w./{}-])(out/[\w./-]*?\w\.[A-Za-z0-9]+)(?![\w{}/.-])")
REDIRECT = re.compile(r"(?:^|(?<=\s))>>?\s*([\w./-]+)", re.M)
# What a block needs of the extras, by what it mentions: without the extra (a clone
# installed without '.[all]') the block is skipped, as the other tests skip.
EXTRAS = {"pxr": re.compile(r"\.usd[acz]?\b|formats\.usd\b"),
          "pyvista": re.compile(r"--thumbnail|mocapfit render|mocapfit\.render\b"),
          "distributed": re.compile(r"\bdistributed\b|--scheduler")}
TIMEOUT = 180  # seconds per block: a hang fails its test instead of the suite
# (doc, text in the block) -> reason: blocks that fail because of a known code bug
# elsewhere (strict: the test fails once the bug is fixed, so this list stays true).
XFAIL = {}


def parse(path):
    """The fenced blocks of a markdown file: dicts with doc, line (of the opening fence),
    lang, text (indentation of the fence removed) and directive ((kind, arg) or None)."""
    doc = path.relative_to(ROOT).as_posix()
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, start = len(m["indent"]), i
        i += 1
        body = []
        while i < len(lines) and lines[i].strip() != "```":
            body.append(lines[i][indent:] if lines[i][:indent].strip() == "" else lines[i])
            i += 1
        if i == len(lines):
            raise AssertionError(f"{doc}:{start + 1}: unclosed ``` fence")
        i += 1
        prev = next((ln for ln in reversed(lines[:start]) if ln.strip()), "")
        d = DIRECTIVE.match(prev)
        if d and d["kind"] not in KINDS:
            raise AssertionError(f"{doc}:{start}: unknown docs-test directive '{d['kind']}'")
        blocks.append({"doc": doc, "line": start + 1, "lang": m["lang"], "text": "\n".join(body) + "\n",
                       "directive": (d["kind"], d["arg"].strip("() ")) if d else None})
    return blocks


ALL = {p: parse(p) for p in DOCS}


def first_setup_block(blocks):
    return next(b for b in blocks if b["lang"] == "sh")


def runnable():
    out = []
    for path, blocks in ALL.items():
        setup = first_setup_block(blocks) if path.name == "README.md" else None
        for b in blocks:
            if b["lang"] not in RUN:
                continue
            marks = []
            if b["directive"] and b["directive"][0] == "skip":
                marks.append(pytest.mark.skip(reason=b["directive"][1] or "marked skip in the markdown"))
            uses = b["text"] + "".join(w["text"] for w in blocks if w["directive"] and w["directive"][0] == "write"
                                       and w["directive"][1] in b["text"])
            for module, pattern in EXTRAS.items():
                if pattern.search(uses) and importlib.util.find_spec(module) is None:
                    marks.append(pytest.mark.skip(reason=f"needs {module} (an extra that is not installed)"))
            for (doc, text), reason in XFAIL.items():
                if doc == b["doc"] and text in b["text"]:
                    marks.append(pytest.mark.xfail(reason=reason, strict=True))
            out.append(pytest.param({**b, "setup": b is setup}, id=f"{b['doc']}:{b['line']}", marks=marks))
    return out


def without_setup(text):
    """The README's set-up pair minus the install and the test run: the commands of
    each line joined by && except those, e.g. just 'mkdir -p out && mocapfit stitch ...'."""
    kept = []
    for line in text.splitlines():
        parts = [p for p in line.split(" && ") if not re.search(r"\bpip install\b|\bpytest\b", p)]
        if parts:
            kept.append(" && ".join(parts))
    return "\n".join(kept) + "\n"


def written_files(block):
    found = set(OUT_PATH.findall(block["text"]))
    if block["lang"] == "sh":
        found |= {p for p in REDIRECT.findall(block["text"]) if not p.startswith("/dev/")}
    return sorted(found)


def folder_for(block, tmp):
    shutil.copytree(ROOT / "fixtures", tmp / "fixtures")
    shutil.copytree(ROOT / "bench", tmp / "bench", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp / "out").mkdir()
    for b in ALL[ROOT / block["doc"]]:
        if b["directive"] and b["directive"][0] == "write":
            (tmp / b["directive"][1]).write_text(b["text"], encoding="utf-8")


def environment():
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    env.pop("MOCAPFIT_CORPUS", None)  # a user's clone has no corpus: the docs must not need it
    env.pop("PYTHONPATH", None)
    return env


@pytest.mark.parametrize("block", runnable())
def test_doc_block_runs(block, tmp_path):
    folder_for(block, tmp_path)
    text = without_setup(block["text"]) if block["setup"] else block["text"]
    pytest_block = block["directive"] == ("pytest", "")
    if block["lang"] == "sh":
        (tmp_path / "_block.sh").write_text(text)
        cmd = ["bash", "-e", "_block.sh"]
    elif pytest_block:
        (tmp_path / "test_block.py").write_text(text)
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "no:xdist",
               "--rootdir", str(tmp_path), "test_block.py"]
    else:
        (tmp_path / "_block.py").write_text(text)
        cmd = [sys.executable, "_block.py"]
    try:
        r = subprocess.run(cmd, cwd=tmp_path, env=environment(), capture_output=True, text=True,
                           timeout=TIMEOUT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"{block['doc']}:{block['line']}: still running after {TIMEOUT} s\n{e.stderr or ''}")
    where = f"{block['doc']}:{block['line']} ({block['lang']}) exit {r.returncode}"
    assert r.returncode == 0, f"{where}\n--- stdout\n{r.stdout[-4000:]}\n--- stderr\n{r.stderr[-4000:]}"
    if pytest_block:
        assert re.search(r"\b[1-9]\d* passed\b", r.stdout) and "failed" not in r.stdout, r.stdout
    missing = [p for p in written_files(block) if not (tmp_path / p).is_file() or (tmp_path / p).stat().st_size == 0]
    assert not missing, f"{where}: names {missing} but they are missing or empty afterwards"


def test_readme_opens_with_the_two_setup_commands():
    # .ci/run extracts exactly these two lines; the docs test leaves out their install
    # and test run and runs the rest (the main job).
    block = first_setup_block(ALL[ROOT / "README.md"])
    lines = block["text"].splitlines()
    assert len(lines) == 2, lines
    assert re.match(r"python3 -m pip install -e '\.\[all\]' && ", lines[0])
    assert lines[1] == "python3 -m pytest -q -n auto"  # pytest-xdist, from the test extra: one worker per core
    assert "mocapfit stitch" in without_setup(block["text"]) and "pip" not in without_setup(block["text"])


def test_json_blocks_parse_and_the_batch_plans_agree():
    for path, blocks in ALL.items():
        for b in blocks:
            if b["lang"] == "json":
                try:
                    json.loads(b["text"])
                except json.JSONDecodeError as e:
                    pytest.fail(f"{b['doc']}:{b['line'] + e.lineno}: not JSON: {e.msg}")
            if b["lang"] == "toml":
                tomllib.loads(b["text"])
    written = {b["directive"][1]: b["text"] for b in ALL[ROOT / "docs" / "batch.md"]
               if b["directive"] and b["directive"][0] == "write"}
    assert json.loads(written["plan.json"]) == tomllib.loads(written["plan.toml"])


def test_only_the_blocks_that_need_a_server_or_an_install_are_skipped():
    # Skipping is for what a test cannot do (start a cluster, install packages); a slow
    # example is made cheaper instead. This list keeps the skips visible.
    skipped = [(b["doc"], b["directive"][1]) for blocks in ALL.values() for b in blocks
               if b["directive"] and b["directive"][0] == "skip"]
    assert all(re.search(r"Dask|install", reason) for _, reason in skipped), skipped
    assert len(skipped) <= 4, skipped
