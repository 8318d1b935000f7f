"""Count the import statements inside functions of the four packages.

    python .ci/function_imports.py [--list]

Prints the count by kind (``first``: grid, agents, coordinator, aquifer;
``std``: the standard library; ``third``: everything else); ``--list`` also
prints each one as ``kind path:line module``. The figures and the reasons
for the imports that stay inside functions are in docs/architecture.md.
"""

from __future__ import annotations

import ast
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("grid", "agents", "coordinator", "aquifer")


def function_imports(root: Path = ROOT) -> list[tuple[str, str, str]]:
    """``(kind, path:line, module)`` of every import statement inside a function."""
    found: list[tuple[str, str, str]] = []

    class Visitor(ast.NodeVisitor):
        def __init__(self, path: str) -> None:
            self.path, self.depth = path, 0

        def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
            self.depth += 1
            self.generic_visit(node)
            self.depth -= 1

        visit_AsyncFunctionDef = visit_FunctionDef

        def _import(self, node: ast.Import | ast.ImportFrom) -> None:
            if not self.depth:
                return
            if isinstance(node, ast.ImportFrom):
                name = "." * node.level + (node.module or "")
                top = "." if node.level else name.split(".")[0]
            else:
                name = node.names[0].name
                top = name.split(".")[0]
            kind = "first" if top in PACKAGES or top == "." else "std" if top in sys.stdlib_module_names else "third"
            found.append((kind, f"{self.path}:{node.lineno}", name))

        visit_Import = visit_ImportFrom = _import

    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            Visitor(str(path.relative_to(root))).visit(ast.parse(path.read_text()))
    return found


def main() -> int:
    found = function_imports()
    counts = Counter(kind for kind, _, _ in found)
    print(
        f"{len(found)} import statements inside functions:",
        ", ".join(f"{k} {counts[k]}" for k in ("first", "third", "std")),
    )
    if "--list" in sys.argv[1:]:
        for row in sorted(found):
            print(*row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
