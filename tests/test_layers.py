"""The house's boundaries, read from the source (no module is run but the first test's):

* the core (``mocapfit/``) needs no formats, CLI or pictures;
* modules import one another without circles, and no private name crosses modules;
* a family package (``mocapfit/body/``, ``formats/usd/``, ``cli/batch/``, …) is imported
  from outside only through its face (its ``__init__``), never a module of it, and its
  own modules never import that face;
* no folder holds more than 12 modules; no core function is longer than 80 lines or takes
  more than 8 parameters (options records instead).
"""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Source folders and the package each is installed as.
TOPS = {"mocapfit": "mocapfit", "formats": "mocapfit.formats", "cli": "mocapfit.cli", "render": "mocapfit.render"}
MAX_MODULES_PER_FOLDER = 12
MAX_FUNCTION_LINES = 80
MAX_PARAMETERS = 8


def _modules():
    """Dotted module name -> path for every module under the source folders (a package
    by its ``__init__.py``)."""
    out = {}
    for folder, package in TOPS.items():
        for p in sorted((ROOT / folder).rglob("*.py")):
            parts = [package] + list(p.relative_to(ROOT / folder).parent.parts)
            name = ".".join(parts) if p.stem == "__init__" else ".".join(parts + [p.stem])
            out[name] = p
    return out


MODULES = _modules()
PACKAGES = {n for n, p in MODULES.items() if p.name == "__init__.py"}
# Family packages: the packages below the four source folders' own.
FAMILIES = sorted(PACKAGES - set(TOPS.values()))


def is_core(name):
    return name == "mocapfit" or name.split(".")[1] not in ("formats", "cli", "render")


def family_of(name):
    return next((f for f in FAMILIES if name == f or name.startswith(f + ".")), None)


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


def _imports(name):
    """``[(line, top_level, module, imported name or None)]`` of module ``name``: each
    project module it imports from (``module``), and the name taken from it (None for
    ``import module``; a submodule taken by name is reported as that module, name None)."""
    path = MODULES[name]
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node, top in _walk_imports(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, top, a.name, None) for a in node.names if a.name in MODULES]
            continue
        if node.level:
            base = package.split(".")[:len(package.split(".")) - node.level + 1]
            source = ".".join(base + ([node.module] if node.module else []))
        else:
            source = node.module or ""
        if source not in MODULES:
            continue
        for a in node.names:
            sub = f"{source}.{a.name}"
            out.append((node.lineno, top, sub, None) if sub in MODULES else (node.lineno, top, source, a.name))
    return out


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


def test_the_modules_were_found():
    assert {"mocapfit.quat", "mocapfit.body", "mocapfit.fitting.fitter", "mocapfit.stitch.stitcher",
            "mocapfit.library.store", "mocapfit.formats.bvh.read", "mocapfit.formats.usd.read",
            "mocapfit.cli.batch.plans", "mocapfit.render.scene"} <= set(MODULES)
    assert len(FAMILIES) >= 9


def test_every_core_module_imports_with_formats_cli_and_render_blocked():
    core = sorted(n for n in MODULES if is_core(n))
    code = f"""
import importlib, importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[:2] in (["mocapfit", "formats"], ["mocapfit", "cli"], ["mocapfit", "render"]):
            raise ImportError("the core imported " + name)
        return None
sys.meta_path.insert(0, Block())
for m in {[m for m in core if not m.endswith("__main__")]!r}:
    importlib.import_module(m)
print("ok")
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
    assert len(core) > 40


def test_modules_import_one_another_without_circles():
    graph = {n: {m for _, top, m, _ in _imports(n) if top and m != n} for n in MODULES}
    _assert_no_circle(graph)
    assert "mocapfit.fitting" in graph["mocapfit.stitch.stitcher"] and not graph["mocapfit.quat"]


def test_no_private_name_crosses_modules():
    private = []
    for n in MODULES:
        for line, _, m, name in _imports(n):
            if name and name.startswith("_") and not name.startswith("__") and m != n:
                private.append(f"{n}:{line} {name} from {m}")
    assert private == [], "private names imported across modules: " + "; ".join(private)


def test_outsiders_import_a_family_only_through_its_face():
    wrong = []
    for n in MODULES:
        mine = family_of(n)
        for line, _, m, name in _imports(n):
            fam = family_of(m)
            if fam is None:
                continue
            if fam == mine:
                if m == fam and n != fam:  # a member through its own face: a circle in waiting
                    wrong.append(f"{n}:{line} imports its own face {fam}")
            elif m != fam:
                wrong.append(f"{n}:{line} imports {m}{'' if name is None else ' ' + name} (not {fam}'s face)")
    assert wrong == [], "; ".join(wrong)


def test_no_folder_holds_more_than_12_modules():
    folders = {}
    for p in MODULES.values():
        if p.stem not in ("__init__", "__main__"):
            folders.setdefault(p.parent.relative_to(ROOT).as_posix(), []).append(p.stem)
    over = {f: len(ms) for f, ms in folders.items() if len(ms) > MAX_MODULES_PER_FOLDER}
    assert over == {}


def _functions(path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            params = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs)
            if a.args and a.args[0].arg in ("self", "cls"):
                params -= 1
            yield node.name, node.lineno, node.end_lineno - node.lineno + 1, params


def test_no_core_function_is_over_80_lines_or_8_parameters():
    over = []
    for n, p in MODULES.items():
        if not is_core(n):
            continue
        for fn, line, length, params in _functions(p):
            if length > MAX_FUNCTION_LINES or params > MAX_PARAMETERS:
                over.append(f"{p.relative_to(ROOT)}:{line} {fn} ({length} lines, {params} parameters)")
    assert over == [], "\n".join(over)


def test_formats_groups_gather_through_their_faces():
    graph = {n: {m for _, top, m, _ in _imports(n) if top} for n in MODULES if n.startswith("mocapfit.formats")}
    bvh = {m for m in graph if family_of(m) == "mocapfit.formats.bvh"}
    usd = {m for m in graph if family_of(m) == "mocapfit.formats.usd"}
    assert {"mocapfit.formats.bvh.read", "mocapfit.formats.bvh.write", "mocapfit.formats.bvh.syntax"} <= bvh
    assert {"mocapfit.formats.usd.read", "mocapfit.formats.usd.pxr", "mocapfit.formats.usd.layout"} <= usd
    shared = {"mocapfit.formats.channels", "mocapfit.formats.atomic"}
    assert shared <= set().union(*(graph[m] for m in bvh)) & set().union(*(graph[m] for m in usd))
    assert not graph["mocapfit.formats.atomic"] & set(graph)
    # the pxr boundary and the shared layout, the BVH syntax and decimals import no format module
    for m in ("usd.pxr", "usd.layout", "bvh.syntax", "bvh.decimals"):
        assert not graph[f"mocapfit.formats.{m}"] & set(graph), m
    # the writer does not depend on the reader's modules (nor they on it)
    assert graph["mocapfit.formats.bvh.write"] & bvh == {"mocapfit.formats.bvh.syntax"}
    assert not any("mocapfit.formats.bvh.write" in graph[m] for m in bvh - {"mocapfit.formats.bvh"})


def test_formats_imports_inside_functions_only_what_stays_lazy():
    # pxr and scipy are optional or heavy; ctypes and signal set the USD child's death
    # signal where Linux has one (inside a suppress: not every platform has it).
    lazy = {"pxr", "scipy", "ctypes", "signal"}
    found = set()
    for name, path in MODULES.items():
        if name.startswith("mocapfit.formats"):
            for node, top in _walk_imports(ast.parse(path.read_text())):
                if not top:
                    mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or "."]
                    found.update((name, m.split(".")[0] if m[0] != "." else m) for m in mods)
    assert {m for _, m in found} <= lazy, sorted(found)


def test_every_package_is_installed():
    # A plain (non-editable) install ships only the packages pyproject.toml lists.
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    assert listed == PACKAGES
