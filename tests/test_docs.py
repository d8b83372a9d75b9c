"""The README stays a page for users, and what the docs say about the code is what the code
does: README.md within 150 lines, the two commands first, every link into the repository
pointing at a file that exists, and the architecture page's rule tables made from
tests/test_architecture.py."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path
from types import ModuleType

from tests.test_architecture import ALLOWED, LAYERS

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
LINK = re.compile(r"\]\(([^)#\s]+)(#[^)\s]*)?\)")


def local_links(text: str) -> list[str]:
    return [m.group(1) for m in LINK.finditer(text) if "://" not in m.group(1)]


def test_the_readme_is_at_most_150_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 150, f"README.md has {n} lines; move the detail into docs/"


def test_the_readme_shows_the_two_commands_before_anything_else_it_explains():
    text = README.read_text(encoding="utf-8")
    first_section = text.index("\n## ")
    assert text.index("## Two commands") == first_section + 1
    block = text[first_section:text.index("\n## ", first_section + 1)]
    assert "make demo" in block and "make test" in block


def test_every_link_in_the_readme_points_to_a_file_that_exists():
    links = local_links(README.read_text(encoding="utf-8"))
    assert any(link.startswith("docs/") for link in links), "the README links into docs/"
    missing = [link for link in links if not (ROOT / link).is_file()]
    assert not missing, f"README.md links to files that do not exist: {missing}"


def test_every_docs_page_the_readme_links_is_in_the_site_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    pages = [link.removeprefix("docs/") for link in local_links(README.read_text("utf-8"))
             if link.startswith("docs/")]
    missing = [p for p in pages if f": {p}" not in nav]
    assert not missing, f"pages the README links but mkdocs.yml's nav lacks: {missing}"


def _hooks() -> ModuleType:
    spec = importlib.util.spec_from_file_location("docs_hooks", ROOT / "docs" / "hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_architecture_page_gets_its_rule_tables_from_the_architecture_test():
    hooks = _hooks()
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert all(marker in page for marker in hooks.MARKERS)
    assert hooks.rules() == (ALLOWED, LAYERS)
    built = hooks.render(page)
    for pkg, order in LAYERS.items():
        assert f"| `{pkg}` | " + ", ".join(f"`{f}`" if f else "top level" for f in order) in built
    assert "| `ilc` | nothing of ours |" in built
    assert "| `runtime` | `bridges`, `ilc`, `sim` |" in built


def test_every_test_the_architecture_page_names_exists():
    page = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    named = re.findall(r"`(tests/[\w/]+\.py)::(test_\w+)`", page)
    assert len(named) >= 6
    for path, test in named:
        source = (ROOT / path).read_text(encoding="utf-8")
        assert f"def {test}(" in source, f"{path} has no {test}"


def test_every_page_of_the_docs_is_in_the_site_nav():
    nav = (ROOT / "mkdocs.yml").read_text(encoding="utf-8")
    pages = sorted(p.name for p in (ROOT / "docs").glob("*.md"))
    missing = [p for p in pages if f": {p}" not in nav]
    assert not missing, f"add these pages to the nav of mkdocs.yml: {missing}"
