"""The layering rules of docs/architecture.md, checked over the package's import graph.

The graph is read from the source with ``ast`` (every ``import`` statement, including the ones
inside functions, which run on first use; imports under ``if TYPE_CHECKING:`` are left out since
they never run). Modules are named as installed: ``cli/`` is ``depthlabels.cli``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = {"depthlabels": REPO / "depthlabels", "depthlabels.cli": REPO / "cli"}

# The core: one sample's targets from boxes and matrices. It must stay importable without the
# store, the CLI, the evaluation or torch.
CORE = ("depthlabels.config", "depthlabels.geometry", "depthlabels.frame", "depthlabels.boxes",
        "depthlabels.raster", "depthlabels.discretize", "depthlabels.targets", "depthlabels._parse",
        "depthlabels._kernels")


def _module_files() -> dict[str, Path]:
    modules = {}
    for package, root in ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join([package, *parts])] = path
    return modules


def _is_type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(path: Path, module: str) -> list[tuple[str, list[str]]]:
    """``(base, names)`` of every import in one source file, made absolute.

    ``import a.b`` gives ``("a.b", [])``; ``from .x import y`` inside ``pkg`` gives ``("pkg.x", ["y"])``.
    """
    is_package = path.name == "__init__.py"
    package_parts = module.split(".") if is_package else module.split(".")[:-1]
    found: list[tuple[str, list[str]]] = []

    def visit(node: ast.AST) -> None:
        if _is_type_checking_block(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((alias.name, []) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package_parts[: len(package_parts) - node.level + 1]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.append((base, [alias.name for alias in node.names]))
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), filename=str(path)))
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    """Module -> the package modules (and ``external:<top-level>`` packages) it imports."""
    files = _module_files()
    edges: dict[str, set[str]] = {}
    for module, path in files.items():
        targets = set()
        for base, names in _imports(path, module):
            if base != "depthlabels" and not base.startswith("depthlabels."):
                targets.add("external:" + base.split(".")[0])
                continue
            submodules = [f"{base}.{name}" for name in names if f"{base}.{name}" in files]
            targets.update(submodules)
            if len(submodules) < len(names) or not names:
                # attributes of a module, or a plain import: the module itself
                while base not in files and "." in base:
                    base = base.rsplit(".", 1)[0]
                targets.add(base)
        targets.discard(module)
        edges[module] = targets
    return edges


def _within(module: str, prefix: str) -> bool:
    return module == prefix or module.startswith(prefix + ".")


def _internal(targets: set[str]) -> set[str]:
    return {t for t in targets if not t.startswith("external:")}


def test_graph_is_read(graph):
    # guards the reader itself: these imports exist, so a broken parser fails here
    assert "depthlabels.cli.main" in graph
    assert any(_within(t, "depthlabels.errors") for t in graph["depthlabels.config"])
    assert "external:numba" in set().union(*(graph[m] for m in graph if _within(m, "depthlabels._kernels")))


def test_no_import_cycles(graph):
    def deps(module):
        return _internal(graph[module])

    cycles = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def walk(module):
        state[module] = 1
        stack.append(module)
        for target in sorted(deps(module)):
            if state.get(target) == 1:
                cycles.append(stack[stack.index(target):] + [target])
            elif target not in state:
                walk(target)
        stack.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            walk(module)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_kernels_import_only_their_constants(graph):
    for module, targets in graph.items():
        if _within(module, "depthlabels._kernels"):
            outside = {t for t in _internal(targets) if not _within(t, "depthlabels._kernels")}
            assert not outside, f"{module} imports {sorted(outside)}"


@pytest.mark.parametrize("forbidden", ["depthlabels.store", "depthlabels.precompute", "depthlabels.cli",
                                       "depthlabels.eval", "depthlabels.model", "depthlabels.training",
                                       "external:torch", "external:click", "external:zarr"])
def test_core_is_independent(graph, forbidden):
    for module, targets in graph.items():
        if any(_within(module, core) for core in CORE):
            assert not any(_within(t, forbidden) for t in targets), f"{module} imports {forbidden}"


@pytest.mark.parametrize("forbidden", ["depthlabels.store", "depthlabels.precompute", "depthlabels.cli",
                                       "depthlabels.model", "external:torch", "external:click"])
def test_eval_is_independent_of_the_store(graph, forbidden):
    for module, targets in graph.items():
        if _within(module, "depthlabels.eval"):
            assert not any(_within(t, forbidden) for t in targets), f"{module} imports {forbidden}"


def test_library_never_imports_click_and_torch_only_in_model(graph):
    for module, targets in graph.items():
        if _within(module, "depthlabels.cli"):
            continue
        assert "external:click" not in targets, module
        if not _within(module, "depthlabels.model"):
            assert "external:torch" not in targets, module


def test_nothing_imports_the_cli(graph):
    for module, targets in graph.items():
        if not _within(module, "depthlabels.cli") and module != "depthlabels.__main__":
            assert not any(_within(t, "depthlabels.cli") for t in targets), module


def test_the_architecture_page_names_every_module():
    """docs/architecture.md's layout table names every top-level module and subpackage, and
    every module it names in `backticks` exists (so the page follows a move)."""
    text = (REPO / "docs" / "architecture.md").read_text()
    package = ROOTS["depthlabels"]
    rooms = {p.name for p in package.glob("*.py")} | {p.name + "/" for p in package.iterdir()
                                                      if (p / "__init__.py").is_file()}
    unnamed = sorted(r for r in rooms - {"_version.py", "__init__.py"} if f"`{r}" not in text
                     and f"`depthlabels/{r}" not in text)
    assert not unnamed, f"docs/architecture.md does not name {unnamed}"
    named = set(re.findall(r"`((?:[a-z_]+/)*[a-z_]+\.py)`", text))  # relative to its row's folder
    files = {p.relative_to(REPO).as_posix() for folder in ("depthlabels", "cli", "tests")
             for p in (REPO / folder).rglob("*.py")}
    missing = sorted(n for n in named if not any(f == n or f.endswith("/" + n) for f in files))
    assert not missing, f"docs/architecture.md names modules that do not exist: {missing}"
