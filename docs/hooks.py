"""MkDocs hook: the architecture page's package and layer tables, made at build time from
`ALLOWED` and `LAYERS` in tests/test_architecture.py (the gate), so the page cannot drift
from what the test enforces. The page holds the markers `<!-- packages -->` and
`<!-- layers -->` where the tables go."""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

GATE = Path(__file__).resolve().parents[1] / "tests" / "test_architecture.py"
MARKERS = ("<!-- packages -->", "<!-- layers -->")


def rules(source: str | None = None) -> tuple[dict[str, set[str]], dict[str, tuple[str, ...]]]:
    """ALLOWED and LAYERS as the architecture test defines them (read, not imported)."""
    tree = ast.parse(source if source is not None else GATE.read_text(encoding="utf-8"))
    found: dict[str, Any] = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and \
                isinstance(node.targets[0], ast.Name) and node.targets[0].id in ("ALLOWED",
                                                                                  "LAYERS"):
            found[node.targets[0].id] = ast.literal_eval(node.value)
    return found["ALLOWED"], found["LAYERS"]


def _names(items: list[str] | tuple[str, ...]) -> str:
    return ", ".join(f"`{i}`" if i else "top level" for i in items)


def tables() -> dict[str, str]:
    allowed, layers = rules()
    packages = ["| package | may import |", "|---|---|"]
    for pkg, may in sorted(allowed.items()):
        others = sorted(set(may) - {pkg})
        packages.append(f"| `{pkg}` | {_names(others) if others else 'nothing of ours'} |")
    order = ["| package | folders, lowest first |", "|---|---|"]
    order += [f"| `{pkg}` | {_names(folders)} |" for pkg, folders in layers.items()]
    return {MARKERS[0]: "\n".join(packages), MARKERS[1]: "\n".join(order)}


def render(markdown: str) -> str:
    for marker, table in tables().items():
        markdown = markdown.replace(marker, table)
    return markdown


def on_page_markdown(markdown: str, page: Any, **_: Any) -> str:
    return render(markdown) if page.file.src_uri == "architecture.md" else markdown
