"""The package's import graph: no circles, and the command line on the top floor only.

Every ``import`` of every module counts, function-level (lazy) imports included; imports under
``if TYPE_CHECKING:`` do not (they never run). The walker is checked first on a small package
written here, whose circles are known.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "mrba_tune"

#: Circles another change removes; each entry is the set of modules of one circle. Remove the
#: entry when that change lands (the test then holds the package to it).
ALLOWED_CIRCLES: frozenset[frozenset[str]] = frozenset()
#: Modules that may import the command line: the command line itself and ``python -m``.
CLI_IMPORTERS = ("mrba_tune.cli", "mrba_tune.__main__")


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imported_names(tree: ast.AST, module: str, is_package: bool) -> Iterator[str]:
    """Every module name an import in ``tree`` may refer to (``from a import b``: a and a.b)."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                yield from _imported_names(child, module, is_package)
            continue
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                source = ".".join([*base, *([node.module] if node.module else [])])
            else:
                source = node.module or ""
            yield source
            yield from (f"{source}.{alias.name}" for alias in node.names)
        yield from _imported_names(node, module, is_package)


def import_graph(package: Path) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports (anywhere in its code)."""
    root = package.parent
    files = {_module_name(path, root): path for path in package.rglob("*.py")}
    graph = {}
    for name, path in files.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        names = set(_imported_names(tree, name, path.name == "__init__.py"))
        graph[name] = {n for n in names if n in files and n != name}
    return graph


def circles(graph: Mapping[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[frozenset[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in sorted(graph[node]):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(frozenset(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_walker_finds_lazy_circles_and_skips_type_checking_imports(tmp_path: Path) -> None:
    package = tmp_path / "toy"
    (package / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "",
        "a.py": "from toy.b import thing\n",
        "b.py": "def thing():\n    from toy import c\n    return c\n",
        "c.py": "import toy.a\n",  # a -> b -> c -> a: a circle through a lazy import
        "d.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from toy import e\n",
        "e.py": "from . import d\n",  # d -> e only for the type checker: no circle
        "sub/__init__.py": "from .f import g\n",
        "sub/f.py": "from .. import sub\ng = 1\n",  # relative imports both ways: a circle
    }
    for name, text in files.items():
        (package / name).write_text(text, encoding="utf-8")
    graph = import_graph(package)
    assert graph["toy.b"] == {"toy", "toy.c"}
    assert graph["toy.d"] == set()
    assert graph["toy.e"] == {"toy", "toy.d"}
    assert sorted(map(sorted, circles(graph))) == [
        ["toy.a", "toy.b", "toy.c"],
        ["toy.sub", "toy.sub.f"],
    ]


def test_the_package_has_no_import_circles() -> None:
    found = set(circles(import_graph(PACKAGE)))
    assert found - ALLOWED_CIRCLES == set()


def test_nothing_below_the_command_line_imports_it() -> None:
    offenders = {
        module: sorted(t for t in targets if t == "mrba_tune.cli" or t.startswith("mrba_tune.cli."))
        for module, targets in import_graph(PACKAGE).items()
        if not any(module == top or module.startswith(top + ".") for top in CLI_IMPORTERS)
    }
    assert {module: found for module, found in offenders.items() if found} == {}


def test_import_mrba_tune_stays_cheap() -> None:
    """``import mrba_tune`` loads none of the heavy or optional dependencies."""
    heavy = ("casadi", "matplotlib", "pandas", "scipy", "control", "ezc3d", "pyarrow", "numpy")
    code = (
        "import sys, mrba_tune\n"
        f"print(','.join(m for m in {heavy!r} if m in sys.modules))\n"
        "print(len(mrba_tune.__all__))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded, count = done.stdout.splitlines()
    assert loaded == ""
    assert int(count) > 0
