"""The engine stays pure: importing it pulls in no web, database or app code."""

import subprocess
import sys


def test_engine_imports_no_service_code():
    code = (
        "import sys, liaison, liaison.montecarlo, liaison.metrics, liaison.crlb, liaison.fields, liaison.figures, liaison.cli;"
        "bad = [m for m in ('app', 'fastapi', 'sqlmodel', 'sqlalchemy', 'uvicorn', 'starlette') if m in sys.modules];"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"engine imported {out}"


def test_the_service_imports_without_the_numerical_stack():
    """Importing the service (every request handler) loads neither Numba nor scipy.stats nor
    xarray: they cost it about a second and the memory of every process that starts it; the
    worker loads them with the first trial."""
    code = ("import sys, app.main; print(','.join(m for m in ('numba', 'scipy.stats', 'scipy.special', 'xarray', "
            "'liaison._kernels') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "", f"app.main imported {out}"


def _module_imports() -> dict[str, set[str]]:
    """Every module of liaison/ -> the liaison modules it imports (at any depth of its code:
    a function-level import is an edge too, as the circle it hides is still one). The
    top-level ``liaison/__init__`` is left out: it imports nothing when loaded, and its lazy
    notebook API (``liaison.run``, ...) is the one deliberate late import."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "liaison"
    names = {".".join(p.relative_to(root.parent).with_suffix("").parts).removesuffix(".__init__"): p
             for p in root.rglob("*.py")}
    graph = {}
    for name, path in names.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("liaison"):
                subs = {f"{node.module}.{a.name}" for a in node.names} & set(names)
                deps |= subs  # ``from pkg import submodule``: an edge to the submodule, not to pkg's __init__
                if len(subs) < len(node.names):
                    deps.add(node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name.startswith("liaison"))
        graph[name] = {d for d in deps if d in names and d != name and d != "liaison"}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of ``graph`` (a list of modules, the first repeated at the end), or None.
    A package's ``__init__`` is not an edge to its submodules unless it imports them."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for d in sorted(graph[m]):
            if state.get(d) == "open":
                return stack[stack.index(d):] + [d]
            if d not in state and (found := visit(d)):
                return found
        state[m] = "done"
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_no_import_circle_in_the_engine():
    """No module of liaison/ imports, directly or through others, a module that imports it back
    (the estimator once had augmented -> estimate -> ekf -> augmented)."""
    graph = _module_imports()
    assert "liaison.estimator.pipeline" in graph and graph["liaison.estimator.pipeline"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_circle_finder_finds_a_circle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None
