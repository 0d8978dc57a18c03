"""The house rules a reader relies on, checked on the source: no module over 500 lines
(the OCP's spec docstring aside), no function over 80, and no import circle between the
lab's modules (imports at module level; an import inside a function is a deliberate
deferral)."""

from __future__ import annotations

import ast
from pathlib import Path

from lab.paths import REPO

MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
SPEC_DOCSTRING = {"lab/control/mpc/ocp.py"}  # its docstring states the problem


def _sources() -> dict[str, ast.Module]:
    files = [*sorted((REPO / "lab").rglob("*.py")), REPO / "app.py"]
    return {str(p.relative_to(REPO)): ast.parse(p.read_text(), str(p)) for p in files}


def _module_lines(rel: str, tree: ast.Module) -> int:
    n = len((REPO / rel).read_text().splitlines())
    if rel in SPEC_DOCSTRING:
        n -= len((ast.get_docstring(tree, clean=False) or "").splitlines())
    return n


def test_no_module_is_longer_than_500_lines():
    lines = {rel: _module_lines(rel, t) for rel, t in _sources().items()}
    long = {rel: n for rel, n in lines.items() if n > MAX_MODULE_LINES}
    assert not long, long


def test_no_function_is_longer_than_80_lines():
    long = {
        f"{rel}:{node.lineno} {node.name}": node.end_lineno - node.lineno + 1
        for rel, tree in _sources().items()
        for node in ast.walk(tree)
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        and node.end_lineno is not None
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    }
    assert not long, long


def _module_name(rel: str) -> str:
    parts = Path(rel).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.Module, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The lab modules ``name`` imports at module level (``from a import b`` counts ``a.b``
    when that is a module, else ``a``)."""
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name in known}
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            base = node.module
            if node.level:  # relative
                pkg = name.split(".") if is_package else name.split(".")[:-1]
                base = ".".join([*pkg[: len(pkg) - node.level + 1], node.module])
            for a in node.names:
                sub = f"{base}.{a.name}"
                out.add(sub if sub in known else base)
    return {m for m in out if m in known and m != name}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed ``graph`` (a path that ends where it starts), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                return [*path[path.index(d) :], d]
            if d not in state and (found := visit(d, [*path, d])) is not None:
                return found
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m, [m])) is not None:
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_lab_has_no_import_circle():
    """Between modules: an import of a package counts as importing what its face
    re-exports (the modules its ``__init__`` imports), so a cycle through a package's
    face is a cycle between the modules behind it."""
    names = {_module_name(rel): (rel, t) for rel, t in _sources().items()}
    known = set(names)
    direct = {
        m: _imports(t, m, rel.endswith("__init__.py"), known) for m, (rel, t) in names.items()
    }
    packages = {m for m, (rel, _) in names.items() if rel.endswith("__init__.py")}

    def behind(m: str, seen: frozenset = frozenset()) -> set[str]:
        if m not in packages:
            return {m}
        return set().union(*(behind(d, seen | {m}) for d in direct[m] if d not in seen))

    graph = {
        m: set().union(*(behind(d) for d in deps)) - {m}
        for m, deps in direct.items()
        if m not in packages
    }
    assert find_cycle(graph) is None


def test_the_policies_page_says_what_the_policy_files_say():
    """``policies/README.md`` is generated (``lab.learning.lineage``); after a policy is
    shipped or evaluated, ``python -m lab.learning.lineage`` rewrites it."""
    from lab.learning.lineage import README, render, run_chain

    assert README.read_text() == render()
    assert run_chain("teacher_push_s0") == ["teacher_push_s0", "teacher_wrench_s0"]


def test_the_evaluation_page_says_what_evals_csv_says():
    """``docs/evaluation.md``'s tables are generated (``lab.eval.tables``); after an
    evaluation, ``python -m lab.eval.tables`` rewrites them."""
    from lab.eval.tables import PAGE, TABLES, render

    text = PAGE.read_text()
    assert all(f"<!-- generated: {name} -->" in text for name in TABLES)
    assert render(text) == text
