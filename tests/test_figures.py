"""Every table docs/ shows is what its bench script makes of the figures it measured: each
committed docs/figures/NAME.md equals `markdown(NAME.json)` of the script the JSON names."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIGURES = ROOT / "docs" / "figures"


def _bench(name: str) -> ModuleType:
    path = ROOT / "bench" / f"{name}.py"
    # A bench imports bench/figures.py as `figures`, as it does when run as a script.
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))
    assert path.is_file(), f"no bench script {path}"
    spec = importlib.util.spec_from_file_location(f"bench_{name}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("source", sorted(FIGURES.glob("*.json")), ids=lambda p: p.stem)
def test_a_committed_table_is_what_its_bench_makes_of_its_json(source: Path) -> None:
    data = json.loads(source.read_text(encoding="utf-8"))
    table = source.with_suffix(".md")
    assert table.is_file(), f"{source.name} has no table beside it"
    made = _bench(data["bench"]).markdown(data).rstrip("\n") + "\n"
    assert table.read_text(encoding="utf-8") == made, (
        f"{table.relative_to(ROOT)} differs from bench/{data['bench']}.py's table of its JSON; "
        f"re-run the bench")


def test_every_table_has_the_figures_it_was_made_from() -> None:
    orphans = [p.name for p in FIGURES.glob("*.md") if not p.with_suffix(".json").is_file()]
    assert not orphans, f"tables without their JSON: {orphans}"
