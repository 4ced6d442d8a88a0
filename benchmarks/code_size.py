"""The largest modules and functions of a source tree (default ``hisrig/``), for before/after notes.

A module's size is its number of lines; a function's (methods, nested functions and lambdas
excluded from their parents' own count: each is listed on its own) is the span of lines from its
``def`` (decorators included) to its last statement, read from the AST.  Usage::

    python benchmarks/code_size.py [ROOT] [--top 5] [--json]
"""

from __future__ import annotations

import argparse
import ast
import json
from pathlib import Path
from typing import Any


def module_sizes(root: Path) -> list[tuple[int, str]]:
    """``(lines, path relative to root's parent)`` of every ``.py`` file below ``root``, largest first."""
    rows = [
        (len(p.read_text(encoding="utf-8").splitlines()), str(p.relative_to(root.parent))) for p in root.rglob("*.py")
    ]
    return sorted(rows, reverse=True)


def function_sizes(root: Path) -> list[tuple[int, str]]:
    """``(lines, "path:line qualified.name")`` of every function and method below ``root``, largest first."""
    rows: list[tuple[int, str]] = []
    for path in root.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        rel = path.relative_to(root.parent)

        def visit(node: ast.AST, prefix: str, rel: Path = rel) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                    first = min([child.lineno, *(d.lineno for d in child.decorator_list)])
                    end = child.end_lineno if child.end_lineno is not None else child.lineno
                    rows.append((end - first + 1, f"{rel}:{child.lineno} {prefix}{child.name}"))
                    visit(child, f"{prefix}{child.name}.")
                elif isinstance(child, ast.ClassDef):
                    visit(child, f"{prefix}{child.name}.")
                else:
                    visit(child, prefix)

        visit(tree, "")
    return sorted(rows, reverse=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("root", nargs="?", default=str(Path(__file__).resolve().parent.parent / "hisrig"))
    parser.add_argument("--top", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    root = Path(args.root).resolve()
    modules = module_sizes(root)
    functions = function_sizes(root)
    doc: dict[str, Any] = {
        "root": str(root),
        "files": len(modules),
        "lines": sum(n for n, _ in modules),
        "modules": modules[: args.top],
        "functions": functions[: args.top],
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return
    print(f"{root}: {doc['files']} modules, {doc['lines']} lines")
    print("largest modules:")
    for n, name in doc["modules"]:
        print(f"  {n:6d}  {name}")
    print("largest functions:")
    for n, name in doc["functions"]:
        print(f"  {n:6d}  {name}")


if __name__ == "__main__":
    main()
