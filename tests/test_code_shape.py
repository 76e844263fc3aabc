"""The code's shape: short functions, no import cycle between the package's parts, no private name imported
across modules, and a light ``import iglnav_geo``."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = ("iglnav_geo", "pipelines")   # pipelines/ installs as iglnav_geo.pipelines (setup.cfg package_dir)
PACKAGE = (*LIBRARY, "networks")       # networks/ as iglnav_geo.networks: in the import checks too
MAX_BODY_LINES = 80
MAX_CLI_BODY_LINES = 60                 # a command parses, calls one pipeline or library function, prints
LONG_ALLOWED = {
    # numba kernels: one nopython loop nest per launch (prange over tiles / Gaussians) that recomputes the forward
    # pass's per-pixel and per-Gaussian state in registers; split into helper calls, the state would have to
    # travel through arrays in the innermost loop
    "iglnav_geo/render/composite_kernels.py::_backward",
    "iglnav_geo/render/project_kernels.py::_project_bwd",
}
HEAVY = ("open3d", "gtsam", "pycolmap", "kiss_icp", "torch")


def _library_files(tops=LIBRARY) -> list[Path]:
    return sorted(p for top in tops for p in (ROOT / top).rglob("*.py"))


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


def _tree(p: Path) -> ast.Module:
    return ast.parse(p.read_text(), filename=str(p))


def body_lines(fn: ast.AST) -> int:
    """Lines from the first statement after the docstring to the end of the last one (0 for a docstring only)."""
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


def long_functions() -> dict[str, int]:
    """``path::name`` -> body lines of every function over its limit (CLI functions: the CLI limit)."""
    out = {}
    for p in _library_files():
        limit = MAX_CLI_BODY_LINES if p.parent.name == "cli" and p.parent.parent.name == "iglnav_geo" \
            else MAX_BODY_LINES
        for n in ast.walk(_tree(p)):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and body_lines(n) > limit:
                out[f"{_rel(p)}::{n.name}"] = body_lines(n)
    return out


def test_body_lines_counts_statements_not_the_docstring():
    fn = ast.parse('def f():\n    """doc\n    more"""\n    a = 1\n\n    return a\n').body[0]
    assert body_lines(fn) == 3
    assert body_lines(ast.parse('def g():\n    """only a docstring"""\n').body[0]) == 0


def test_no_long_functions():
    found = long_functions()
    over = {k: v for k, v in found.items() if k not in LONG_ALLOWED}
    assert not over, f"functions over {MAX_BODY_LINES} body lines ({MAX_CLI_BODY_LINES} in iglnav_geo/cli/): {over}"
    assert not LONG_ALLOWED - set(found), f"allowed long functions that are short now: {LONG_ALLOWED - set(found)}"


# ---------------------------------------------------------------------------------------------------- imports
def module_name(p: Path) -> str:
    """The dotted name ``p`` imports as (``pipelines/x.py`` is ``iglnav_geo.pipelines.x``)."""
    parts = list(p.relative_to(ROOT).with_suffix("").parts)
    if parts[0] in ("pipelines", "networks"):
        parts.insert(0, "iglnav_geo")
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return isinstance(test, (ast.Name, ast.Attribute)) and ast.unparse(test).endswith("TYPE_CHECKING")


def module_level_imports(tree: ast.Module) -> list:
    """Import statements run when the module loads: outside functions, and not under ``if TYPE_CHECKING``."""
    out = []

    def visit(stmts):
        for n in stmts:
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                continue
            if isinstance(n, (ast.Import, ast.ImportFrom)):
                out.append(n)
            elif isinstance(n, ast.If) and _is_type_checking(n.test):
                visit(n.orelse)
            else:
                for field in ("body", "orelse", "finalbody", "handlers"):
                    sub = getattr(n, field, None)
                    if isinstance(sub, list):
                        visit(sub)

    visit(tree.body)
    return out


def imported_names(node, module: str, is_package: bool) -> tuple[str, list[str]]:
    """``(the module imported from, [dotted names])`` of one import statement of ``module``, relative ones
    resolved; for ``import a.b`` the module is ``""``."""
    if isinstance(node, ast.Import):
        return "", [a.name for a in node.names]
    base = module
    if node.level:
        parts = module.split(".")
        keep = len(parts) - node.level + (1 if is_package else 0)
        base = ".".join(parts[:keep] + ([node.module] if node.module else []))
    else:
        base = node.module or ""
    return base, [f"{base}.{a.name}" for a in node.names]


def subpackage_import_graph() -> dict[str, dict[str, list[str]]]:
    """Part -> part -> ``path:line`` of each module-level import between the top-level parts of ``iglnav_geo``
    (its subpackages and modules; ``pipelines`` and ``networks`` are two)."""
    graph: dict = {}
    for p in _library_files(PACKAGE):
        mod = module_name(p)
        src = mod.split(".")
        if len(src) < 2:        # iglnav_geo/__init__.py: the package root re-exports, it is no part
            continue
        for node in module_level_imports(_tree(p)):
            _, names = imported_names(node, mod, p.name == "__init__.py")
            for name in names:
                dst = name.split(".")
                if dst[0] == "iglnav_geo" and len(dst) > 1 and dst[1] != src[1]:
                    graph.setdefault(src[1], {}).setdefault(dst[1], []).append(f"{_rel(p)}:{node.lineno}")
    return graph


def find_cycle(graph: dict) -> list[str]:
    """One cycle ``[a, b, ..., a]`` of the directed graph ``{node: {node: ...}}``, or ``[]``."""
    state: dict = {}
    stack: list = []

    def dfs(a):
        state[a] = "open"
        stack.append(a)
        for b in sorted(graph.get(a, {})):
            if state.get(b) == "open":
                return stack[stack.index(b):] + [b]
            if b not in state:
                c = dfs(b)
                if c:
                    return c
        state[a] = "done"
        stack.pop()
        return []

    for a in sorted(graph):
        if a not in state:
            c = dfs(a)
            if c:
                return c
    return []


def test_find_cycle_finds_one_and_only_one():
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {}}) == []
    assert find_cycle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]


def test_module_level_imports_skip_functions_and_type_checking():
    tree = ast.parse("import a\nif TYPE_CHECKING:\n    import b\ntry:\n    import c\nexcept ImportError:\n"
                     "    import d\nclass K:\n    import e\ndef f():\n    import g\n")
    assert [n.names[0].name for n in module_level_imports(tree)] == ["a", "c", "d", "e"]
    node = ast.parse("from ..geometry import se3").body[0]
    assert imported_names(node, "iglnav_geo.localize.fine", False) == ("iglnav_geo.geometry",
                                                                       ["iglnav_geo.geometry.se3"])


def test_no_import_cycle_between_subpackages():
    graph = subpackage_import_graph()
    assert "geometry" in graph and "localize" in graph["pipelines"]   # the graph sees the imports at all
    cycle = find_cycle(graph)
    where = [f"{a} -> {b}: {graph[a][b][:3]}" for a, b in zip(cycle, cycle[1:])]
    assert not cycle, f"import cycle {' -> '.join(cycle)} ({'; '.join(where)})"


def private_imports() -> list[str]:
    """``path:line module.name`` of every project name starting with one underscore imported from another module
    (``from a.b import _x``), in functions too."""
    out = []
    for p in _library_files(PACKAGE):
        mod = module_name(p)
        for node in ast.walk(_tree(p)):
            if not isinstance(node, ast.ImportFrom):
                continue
            base, _ = imported_names(node, mod, p.name == "__init__.py")
            if base.split(".")[0] != "iglnav_geo":
                continue
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    out.append(f"{_rel(p)}:{node.lineno} {base}.{a.name}")
    return out


def test_no_private_name_imported_across_modules():
    found = private_imports()
    assert not found, f"private names imported from another module (make them public helpers): {found}"


def test_import_iglnav_geo_is_light():
    code = ("import sys, json; import iglnav_geo; "
            f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout) == [], f"import iglnav_geo loads {json.loads(r.stdout)}"


@pytest.mark.parametrize("heavy", ["torch"])
def test_the_lightness_check_sees_a_heavy_import(heavy):
    code = (f"import sys, json; import iglnav_geo, {heavy}; "
            f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert heavy in json.loads(r.stdout)
