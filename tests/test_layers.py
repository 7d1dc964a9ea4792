"""The folder layout is the architecture: lower layers never import higher ones."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "agile_cli"
# Each layer may import the layers listed before it, never those after it.
LAYERS = [
    {"errors", "choices", "interrupts", "robot"},
    {"env", "tracking"},
    {"rl", "symmetry.mirror"},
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
