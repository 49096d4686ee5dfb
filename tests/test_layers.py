"""The core's boundaries: it needs no formats, CLI or pictures, and its modules import
one another without circles."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CORE = sorted(p.stem for p in (ROOT / "mocapfit").glob("*.py") if p.stem != "__main__")


def test_every_core_module_imports_with_formats_cli_and_render_blocked():
    code = f"""
import importlib, importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[:2] in (["mocapfit", "formats"], ["mocapfit", "cli"], ["mocapfit", "render"]):
            raise ImportError("the core imported " + name)
        return None
sys.meta_path.insert(0, Block())
for m in {CORE!r}:
    importlib.import_module("mocapfit." + m if m != "__init__" else "mocapfit")
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
    assert len(CORE) > 20  # the glob found the package


def _core_imports(name):
    """Core modules that ``mocapfit/<name>.py`` imports at its top level (not inside a
    function, where an optional dependency is kept lazy)."""
    tree = ast.parse((ROOT / "mocapfit" / f"{name}.py").read_text())
    out = set()
    for node in tree.body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            if node.module:
                out.add(node.module.split(".")[0])
            else:
                out.update(a.name for a in node.names)
    return out & set(CORE)


def test_core_modules_import_one_another_without_circles():
    graph = {m: _core_imports(m) for m in CORE if m != "__init__"}
    state = {}

    def visit(m, path):
        if state.get(m) == "done":
            return
        assert state.get(m) != "open", f"import circle: {' -> '.join(path + [m])}"
        state[m] = "open"
        for n in sorted(graph.get(m, ())):
            visit(n, path + [m])
        state[m] = "done"

    for m in graph:
        visit(m, [])
    assert graph["ik"] >= {"topology", "limits"} and "ik" not in graph["limits"]
