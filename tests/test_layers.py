"""The folder layout is the architecture: lower layers never import higher ones."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "agile_cli"
# Each layer may import the layers listed before it, never those after it.
LAYERS = [
    {"errors", "choices", "interrupts", "jsonable", "robot"},
    {"env", "tracking"},
    {"rl"},
    {"control"},
    {"run"},
    {"evaluation", "symmetry", "export"},
    {"pipeline"},
    {"bench", "cli"},
]


def _layer(module: str) -> int:
    parts = module.split(".")
    for depth in (2, 1):
        name = ".".join(parts[:depth])
        for index, layer in enumerate(LAYERS):
            if name in layer:
                return index
    raise AssertionError(f"agile_cli.{module} is in no layer: add its package to LAYERS")


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("agile_cli."):
            found.add(node.module.removeprefix("agile_cli."))
        elif isinstance(node, ast.Import):
            found |= {a.name.removeprefix("agile_cli.") for a in node.names if a.name.startswith("agile_cli.")}
    return found


def test_no_module_imports_a_layer_above_its_own():
    uphill = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = ".".join(path.relative_to(PACKAGE).with_suffix("").parts)
        if module in ("__init__", "__main__"):
            continue
        own = _layer(module)
        for imported in _imports(path):
            if _layer(imported) > own:
                uphill.append(f"agile_cli.{module} imports agile_cli.{imported}")
    assert not uphill, "\n".join(uphill)


def _module_names() -> dict[str, Path]:
    return {".".join(p.relative_to(PACKAGE).with_suffix("").parts): p for p in sorted(PACKAGE.rglob("*.py"))}


def _import_targets(path: Path) -> set[str]:
    """Like `_imports`, plus `pkg.name` for `from agile_cli.pkg import name` (a submodule, maybe)."""
    found = set(_imports(path))
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("agile_cli."):
            found |= {f"{node.module.removeprefix('agile_cli.')}.{a.name}" for a in node.names}
    return found


def _resolve(imported: str, modules: dict[str, Path]) -> str | None:
    """`pkg.mod` (or `pkg.mod.name`, a name imported from it) -> the module that defines it."""
    while imported and imported not in modules:
        imported = imported.rpartition(".")[0]
    return imported or None


def test_no_two_modules_import_each_other():
    """Within a layer too: a circle (cli/main.py and the command files once imported each
    other) makes the import order matter and hides which module depends on which."""
    modules = _module_names()
    graph = {m: {r for i in _import_targets(p) if (r := _resolve(i, modules)) and r != m} for m, p in modules.items()}
    cycles = []

    def visit(node: str, path: list[str], on_path: set[str], done: set[str]) -> None:
        on_path.add(node)
        path.append(node)
        for nxt in sorted(graph[node]):
            if nxt in on_path:
                cycles.append(" -> ".join(path[path.index(nxt):] + [nxt]))
            elif nxt not in done:
                visit(nxt, path, on_path, done)
        path.pop()
        on_path.discard(node)
        done.add(node)

    done: set[str] = set()
    for module in sorted(graph):
        if module not in done:
            visit(module, [], set(), done)
    assert not cycles, "\n".join(cycles)
