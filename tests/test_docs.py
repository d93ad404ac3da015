"""The docs stay true to the tree: the code map names every module and nothing that is gone; the
README stays short and its links lead to pages that exist.  (The site itself is built with
``mkdocs build --strict`` by ``make docs``, which fails on a broken link between pages.)"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAYOUT = REPO / "docs" / "layout.md"
MAPPED = ("companion", "sim_vehicle")  # the packages whose every module the map names


def tree_entries(text: str) -> set[str]:
    """The paths the code map's tree names (``companion/link/codec.py``, ``companion/lab/``, ...):
    an entry is the first column of a line of the tree block, nested by its indentation (two spaces a
    level); ``config.py, cli.py`` names two."""
    block = re.search(r"^## The tree\n+```\n(.*?)^```", text, re.M | re.S)
    assert block, f"{LAYOUT}: no '## The tree' code block"
    paths: set[str] = set()
    stack: list[tuple[int, str]] = []  # (indent, directory)
    for line in block.group(1).splitlines():
        if not line.strip() or line.startswith(" " * 20):  # a top-level entry's description wrapped
            continue
        indent = len(line) - len(line.lstrip(" "))
        head = re.match(r"[\w.\-]+/?(?:,\s*[\w.\-]+/?)*", line.strip())
        names = [n.strip() for n in head.group(0).split(",")] if head else []
        while stack and stack[-1][0] >= indent:
            stack.pop()
        parent = "".join(d for _, d in stack)
        for name in names:
            paths.add(parent + name)
        if len(names) == 1 and names[0].endswith("/"):
            stack.append((indent, names[0]))
    return paths


def modules() -> set[str]:
    return {p.relative_to(REPO).as_posix() for pkg in MAPPED for p in (REPO / pkg).rglob("*.py")
            if p.name not in ("__init__.py", "__main__.py") and "__pycache__" not in p.parts}


def test_the_code_map_names_every_module_of_both_packages():
    named = tree_entries(LAYOUT.read_text())
    missing = sorted(modules() - named)
    assert not missing, f"{LAYOUT.relative_to(REPO)}: the tree does not name {missing}"


def test_every_module_the_code_map_names_exists():
    named = {p for p in tree_entries(LAYOUT.read_text()) if p.split("/")[0] in MAPPED}
    gone = sorted(p for p in named if not (REPO / p).exists())
    assert not gone, f"{LAYOUT.relative_to(REPO)}: the tree names {gone}, which are not in the tree"


def test_the_map_reader_nests_by_indentation():
    text = "## The tree\n\n```\npkg/\n  a.py        x\n  sub/        y\n    b.py      z\n  c.py, d.py  w\ntop/          t\n```\n"
    assert tree_entries(text) == {"pkg/", "pkg/a.py", "pkg/sub/", "pkg/sub/b.py", "pkg/c.py", "pkg/d.py", "top/"}


def test_the_readme_is_short_and_its_links_lead_somewhere():
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", readme)
    assert any(link.startswith("docs/") for link in links)
    broken = [link for link in links if "://" not in link and not (REPO / link).exists()]
    assert not broken, broken
