"""The docs stay true to the disk: docs/architecture.md names every module by its path from
the top folder (``mocapfit/fitting/fitter.py``, ``cli/finish.py``; in a subpackage
``mocapfit/<package>/<module>.py``) and names none that is gone, and every section of
docs/algorithm.md that the source or the docs cite exists. Text only: nothing imported."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("mocapfit", "formats", "cli", "render")
ARCHITECTURE = ROOT / "docs" / "architecture.md"
ALGORITHM = ROOT / "docs" / "algorithm.md"
# A module path as the map writes it: a folder of FOLDERS, then names, ending in .py, not
# inside a longer path (``x/cli/a.py``) or name (``cli/a.pyc``); ``cli/a.py:func`` counts.
PATH = re.compile(r"(?<![\w/.-])((?:%s)/(?:\w+/)*\w+\.py)(?![\w/])" % "|".join(FOLDERS))
# Section headings of algorithm.md: "## 5. The fitting algorithm", "### 5.3 The exact pass".
HEADING = re.compile(r"^#{2,4} (\d+(?:\.\d+)*)\.? ", re.M)
# A citation: "algorithm.md §5", "algorithm.md's §5.3", "algorithm.md §2–§3", "§7.5, §9".
SECTION = r"§\d+(?:\.\d+)*"
CITATION = re.compile(r"algorithm\.md(?:'s)?\s+(%s(?:\s*(?:[–,-]|and)\s*%s)*)" % (SECTION, SECTION))
# Where citations live: the code and every document of the repository.
CITING = [*(p for f in (*FOLDERS, "bench", "tests") for p in sorted((ROOT / f).rglob("*.py"))),
          ROOT / "README.md", ROOT / "DEVELOPERS.md", *sorted((ROOT / "docs").glob("*.md"))]


def modules_on_disk():
    """Every ``.py`` file under the four folders, at any depth (``__init__.py`` and
    ``__main__.py`` included), as a path from the top folder."""
    return sorted(p.relative_to(ROOT).as_posix() for f in FOLDERS for p in (ROOT / f).rglob("*.py"))


def sections():
    """The section numbers of docs/algorithm.md ("5", "5.3", …)."""
    return set(HEADING.findall(ALGORITHM.read_text(encoding="utf-8")))


def test_every_module_on_disk_is_named_by_its_path():
    named = set(PATH.findall(ARCHITECTURE.read_text(encoding="utf-8")))
    on_disk = modules_on_disk()
    assert len(on_disk) > 80 and "cli/finish.py" in on_disk  # the walk found the folders
    missing = [m for m in on_disk if m not in named]
    assert not missing, f"docs/architecture.md does not name: {', '.join(missing)}"


def test_every_module_named_exists():
    named = set(PATH.findall(ARCHITECTURE.read_text(encoding="utf-8")))
    assert "mocapfit/fitting/fitter.py" in named
    gone = sorted(m for m in named if not (ROOT / m).is_file())
    assert not gone, f"docs/architecture.md names modules that are not on disk: {', '.join(gone)}"


def test_the_path_pattern_reads_the_map_as_written():
    found = PATH.findall("`cli/finish.py` and `formats/io.py:load_motion`, `mocapfit/library/index.py`; "
                         "not tests/cli/x.py, cli/a.pyc or cli/<package>/<module>.py")
    assert found == ["cli/finish.py", "formats/io.py", "mocapfit/library/index.py"]


def test_algorithm_sections_are_numbered_as_the_source_cites_them():
    have = sections()
    # §1-§7 keep the numbers the source cited (the design's ALGORITHM.md); the exact pass is §5.3.
    assert {str(k) for k in range(1, 11)} <= have and {"5.3", "6.3", "7.7"} <= have


def test_every_cited_algorithm_section_exists():
    have = sections()
    missing = []
    for path in CITING:
        text = path.read_text(encoding="utf-8")
        cited = [n for m in CITATION.finditer(text) for n in re.findall(r"§(\d+(?:\.\d+)*)", m.group(1))]
        if path == ALGORITHM:  # its own cross-references: every § in it
            cited += re.findall(r"§(\d+(?:\.\d+)*)", text)
        missing += [f"{path.relative_to(ROOT)}: §{n}" for n in sorted(set(cited) - have)]
    assert not missing, f"citations of docs/algorithm.md sections it lacks: {'; '.join(missing)}"


def test_the_citation_pattern_reads_ranges_and_lists():
    text = "(docs/algorithm.md §2–§3) algorithm.md's §5.3; algorithm.md §7.5, §9 and §10; §4 alone"
    assert [re.findall(r"§(\d+(?:\.\d+)*)", m.group(1)) for m in CITATION.finditer(text)] == \
        [["2", "3"], ["5.3"], ["7.5", "9", "10"]]


def test_no_file_cites_the_method_outside_the_repository():
    # A user's clone has no ../shared: the method's text is docs/algorithm.md.
    cited = [str(p.relative_to(ROOT)) for p in [*ROOT.glob("*.md"), *(ROOT / "docs").glob("*.md"),
                                                 *(p for d in ("mocapfit", "formats", "cli", "render", "bench")
                                                   for p in (ROOT / d).rglob("*.py"))]
             if "ALGORITHM.md" in p.read_text(encoding="utf-8")]
    assert cited == []
