"""The README and docs/ say what exists: every relative link resolves (its anchor to a
heading), every repository path and every module they name is there, and nothing points
outside the repository."""
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md"] + sorted((ROOT / "docs").rglob("*.md"))
TOP = ("golden", "hdl", "sim", "quadpf", "tests", "constraints", "docs", "examples", ".ci")
TOP_FILES = ("Makefile", "pyproject.toml", "README.md")

LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
CODE = re.compile(r"`([^`\n]+)`")


def _slug(heading):
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def _anchors(page):
    return {_slug(m.group(1)) for m in re.finditer(r"^#+\s+(.+)$", page.read_text(), re.M)}


def _links(page):
    text = re.sub(r"```.*?```", "", page.read_text(), flags=re.S)
    return [m.group(1) for m in LINK.finditer(text) if not re.match(r"[a-z]+:", m.group(1))]


def _named_paths(page):
    """Repository paths in backticks (outputs under build/ are not the repository's)."""
    out = []
    for token in CODE.findall(page.read_text()):
        for word in token.split():
            word = word.strip(".,;:()'\"")
            if word in TOP_FILES or (re.fullmatch(r"[\w.\-]+(/[\w.\-*]+)+/?", word)
                                     and word.split("/")[0] in TOP):
                out.append(word)
    return out


FILE_SUFFIXES = ("json", "py", "md", "csv", "png", "toml", "txt", "bit", "bin", "vcd", "log")


def _named_modules(page):
    return [t for t in CODE.findall(page.read_text())
            if re.fullmatch(r"(golden|hdl|sim|quadpf)(\.[A-Za-z_]\w*)+", t)
            and t.rsplit(".", 1)[1] not in FILE_SUFFIXES]


def _module_exists(name):
    """Whether the dotted ``name`` is a module of the repository, or an attribute (a
    class, a function, a constant, a method) of one."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ImportError:
            continue
        for attr in parts[k:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_link_path_and_module_exists(page):
    bad = []
    for link in _links(page):
        target, _, anchor = link.partition("#")
        path = (page.parent / target).resolve() if target else page
        if not path.exists():
            bad.append(f"link {link}: no {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}")
        elif anchor and path.suffix == ".md" and anchor not in _anchors(path):
            bad.append(f"link {link}: {path.name} has no heading #{anchor}")
    for name in _named_paths(page):
        if not any(ROOT.glob(name.rstrip("/"))):
            bad.append(f"path {name} does not exist")
    for name in _named_modules(page):
        if not _module_exists(name):
            bad.append(f"module {name} does not exist")
    assert not bad, f"{page.relative_to(ROOT)}: " + "; ".join(bad)


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_nothing_points_outside_the_repository(page):
    text = page.read_text()
    assert not re.search(r"\.\./shared|/work/|MODEL_NOTES\.md|INTERFACES\.md", text)


def test_the_readme_is_for_users():
    assert len((ROOT / "README.md").read_text().splitlines()) < 300


def test_a_missing_path_is_found(tmp_path, monkeypatch):
    """The check itself: a page naming a file that is not there fails."""
    page = tmp_path / "page.md"
    page.write_text("See `golden/model/no_such_module.py` and [this](no_such_file.md), "
                    "`golden.model.no_such_module`.\n")
    assert _named_paths(page) == ["golden/model/no_such_module.py"]
    assert _links(page) == ["no_such_file.md"]
    assert not _module_exists("golden.model.no_such_module")
    assert _module_exists("golden.model.filter.run") and _module_exists("hdl.boards")
