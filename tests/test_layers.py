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


def _assert_no_circle(graph):
    """Fail naming the first import circle of ``graph`` (module -> modules it imports)."""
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


def test_core_modules_import_one_another_without_circles():
    graph = {m: _core_imports(m) for m in CORE if m != "__init__"}
    _assert_no_circle(graph)
    assert graph["ik"] >= {"topology", "limits"} and "ik" not in graph["limits"]


# ------------------------------------------------------- formats, cli and render
OUTER = ("formats", "cli", "render")  # folders installed as mocapfit.<name>


def _outer_modules():
    """``"formats.bvh"`` -> its path, for every module of the outer packages
    (``"formats"`` for ``formats/__init__.py``)."""
    out = {}
    for pkg in OUTER:
        for p in sorted((ROOT / pkg).glob("*.py")):
            out[pkg if p.stem == "__init__" else f"{pkg}.{p.stem}"] = p
    return out


def _resolve(module_name, pkg, node):
    """The dotted name (``"formats.bvh"``, ``"quat"`` for the core's ``mocapfit.quat``)
    an ``ImportFrom`` in package ``pkg`` reads from; None for another library."""
    if node.level:
        base = [pkg] + (node.module.split(".") if node.module else [])
        return ".".join(base) if node.level == 1 else None
    parts = (node.module or "").split(".")
    if parts[0] != "mocapfit":
        return None
    return ".".join(parts[1:]) or "mocapfit"


def _walk_imports(tree):
    """``(node, top_level)`` for every import statement; top level means run when the
    module is imported (not inside a function)."""
    stack = [(n, True) for n in tree.body]
    while stack:
        node, top = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node, top
        inner = top and not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
        stack.extend((c, inner) for c in ast.iter_child_nodes(node))


def _outer_graph():
    """Top-level import edges between outer modules, and every private name one module
    takes from another: ``(graph, [(module, line, what)])``."""
    modules = _outer_modules()
    graph, private = {}, []
    for name, path in modules.items():
        pkg = name.split(".")[0]
        tree = ast.parse(path.read_text(), str(path))
        edges, aliases = set(), {}
        for node, top in _walk_imports(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    parts = a.name.split(".")
                    if parts[0] == "mocapfit" and len(parts) > 1:
                        target = ".".join(parts[1:])
                        if a.asname:
                            aliases[a.asname] = target
                        if top and target in modules:
                            edges.add(target)
                continue
            source = _resolve(name, pkg, node)
            if source is None:
                continue
            for a in node.names:
                sub = f"{source}.{a.name}" if source != "mocapfit" else a.name
                if sub in modules or sub.split(".")[-1] in CORE:
                    aliases[a.asname or a.name] = sub  # a module bound to a name
                    target = sub
                else:
                    target = source
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        private.append((name, node.lineno, f"{a.name} from {source}"))
                if top and target in modules and target != name:
                    edges.add(target)
        for node in ast.walk(tree):  # module._private through a module bound by an import
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                private.append((name, node.lineno, f"{node.value.id}.{node.attr}"))
        graph[name] = edges
    return graph, private


def test_formats_cli_and_render_have_no_import_circle_and_share_no_private_name():
    graph, private = _outer_graph()
    assert {"formats.bvh", "formats.usd", "formats.io", "formats.channels", "formats.atomic", "cli.common",
            "render.pictures"} <= set(graph)
    _assert_no_circle(graph)
    assert private == [], "private names imported across modules: " + "; ".join(
        f"{m}:{line} {what}" for m, line, what in private)
    # The edges this test exists for: the readers share channels.py, nothing imports back.
    # BVH and USD support are each a public face (formats/bvh.py, formats/usd.py) over
    # modules of one job each (formats/bvh_*.py, formats/usd_*.py): each as one group.
    bvh = {m for m in graph if m == "formats.bvh" or m.startswith("formats.bvh_")}
    assert {"formats.bvh_read", "formats.bvh_block", "formats.bvh_decimals", "formats.bvh_syntax",
            "formats.bvh_write"} <= bvh
    usd = {m for m in graph if m == "formats.usd" or m.startswith("formats.usd_")}
    assert {"formats.usd_build", "formats.usd_export", "formats.usd_read", "formats.usd_checks",
            "formats.usd_inspect", "formats.usd_pxr", "formats.usd_layout"} <= usd
    bvh_imports = set().union(*(graph[m] for m in bvh)) - bvh
    usd_imports = set().union(*(graph[m] for m in usd)) - usd
    assert {"formats.channels", "formats.atomic"} <= bvh_imports & usd_imports
    assert graph["formats.atomic"] == set() and "formats.io" not in bvh_imports | usd_imports
    # Each face only gathers: no module of its group imports it back, and the rest of the
    # package imports the group through it (the BVH face also passes on channel_values);
    # the pxr boundary, the shared layout, the BVH syntax and decimals import no format module.
    for group, face, also in ((bvh, "formats.bvh", {"formats.channels"}), (usd, "formats.usd", set())):
        assert graph[face] <= group | also and not any(face in graph[m] for m in group)
        assert all(graph[m] & group <= {face} for m in set(graph) - group)
    assert graph["formats.usd_pxr"] == graph["formats.usd_layout"] == set()
    assert graph["formats.bvh_syntax"] == graph["formats.bvh_decimals"] == set()
    # The writer does not depend on the reader's modules (nor they on it).
    assert graph["formats.bvh_write"] & bvh == {"formats.bvh_syntax"}
    assert not any("formats.bvh_write" in graph[m] for m in bvh - {"formats.bvh"})


def test_formats_imports_inside_functions_only_what_stays_lazy():
    # pxr and scipy are optional or heavy; ctypes and signal set the USD child's death
    # signal where Linux has one (inside a suppress: not every platform has it).
    lazy = {"pxr", "scipy", "ctypes", "signal"}
    found = set()
    for name, path in _outer_modules().items():
        if name.startswith("formats"):
            for node, top in _walk_imports(ast.parse(path.read_text())):
                if not top:
                    mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or "."]
                    found.update((name, m.split(".")[0] if m[0] != "." else m) for m in mods)
    assert {m for _, m in found} <= lazy, sorted(found)
