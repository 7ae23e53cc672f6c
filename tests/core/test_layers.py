"""The layers of docs/ARCHITECTURE.md, held against the code: a module imports only from its own
layer or the layers below it, lazy imports (inside functions) included."""

from __future__ import annotations

import ast
from pathlib import Path

import eventpose

SRC = Path(eventpose.__file__).parent
#: bottom to top, as docs/ARCHITECTURE.md draws them; a name is a top-level module or a package
LAYERS = (
    ("types", "errors", "geometry", "atomic", "device", "progress", "__init__"),
    ("io",),
    ("data",),
    ("models",),
    ("config",),
    ("runs",),
    ("evaluation",),
    ("training",),
    ("deploy",),
    ("simulate",),
    ("workflows",),
    ("cli", "__main__"),
)
LEVEL = {name: level for level, names in enumerate(LAYERS) for name in names}


def _unit(module: str) -> str:
    """The layer unit of a dotted module name under eventpose (``eventpose.data.windows`` -> data)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _imports(path: Path) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "eventpose":
                found += [(node.lineno, f"eventpose.{a.name}") for a in node.names]
            elif node.module.startswith("eventpose."):
                found.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("eventpose.")]
    return found


def test_every_unit_has_a_layer():
    units = {p.stem if p.is_file() else p.name for p in SRC.iterdir()
             if (p.suffix == ".py" or (p / "__init__.py").is_file())}
    assert units == set(LEVEL), sorted(units ^ set(LEVEL))


def test_no_module_imports_a_layer_above_its_own():
    upward = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC)
        source = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        for line, module in _imports(path):
            target = _unit(module)
            if LEVEL[target] > LEVEL[source]:
                upward.append(f"{rel}:{line} ({source}) imports {module} ({target})")
    assert not upward, "\n".join(upward)


def test_at_most_ten_modules_at_the_top_level():
    assert len([p for p in SRC.glob("*.py")]) <= 10
