"""solver/ is pure computation: it imports neither app/ nor drivers/ nor service libraries."""

import ast
from pathlib import Path

FORBIDDEN = {"app", "drivers", "fastapi", "pydantic", "uvicorn", "typer", "httpx", "starlette"}


def test_solver_imports_nothing_from_the_outer_layers():
    root = Path(__file__).parents[1] / "solver"
    offenders = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            for name in names:
                if name.split(".")[0] in FORBIDDEN:
                    offenders.append(f"{path.relative_to(root.parent)}: {name}")
    assert not offenders, offenders
