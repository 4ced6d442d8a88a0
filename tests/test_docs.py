"""The repository stands alone: every document citation resolves to a section of ``docs/``."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SOURCES = [*sorted((ROOT / "hisrig").rglob("*")), *sorted((ROOT / "tests").rglob("*.py")),
           *sorted((ROOT / "benchmarks").rglob("*")), ROOT / "README.md", *sorted(DOCS.glob("*.md"))]
TEXT_SUFFIXES = {".py", ".md", ".toml", ".dbc", ".txt", ".json"}

# "docs/impedance-model.md §2, §3.2 and §4.1", "docs/identification.md §5.2-§5.4"
CITATION = re.compile(r"docs/([\w-]+)\.md((?:(?:,|-|–| |and)*§\d+(?:\.\d+)*)*)")
SECTION = re.compile(r"§(\d+(?:\.\d+)*)")
# a section cited without the docs/ folder (the form of documents outside the repository)
BARE = re.compile(r"(?<![/\w-])(contract|impedance-model|acquisition|identification|house-style|interfaces)\.md")
HEADING = re.compile(r"^#{2,4} (\d+(?:\.\d+)*)\.? ", re.MULTILINE)


def _texts() -> list[tuple[Path, str]]:
    out = []
    for path in SOURCES:
        if path.is_file() and path.suffix in TEXT_SUFFIXES and path != Path(__file__).resolve():
            out.append((path, path.read_text(encoding="utf-8", errors="replace")))
    return out


def _sections(name: str) -> set[str]:
    return set(HEADING.findall((DOCS / f"{name}.md").read_text(encoding="utf-8")))


def test_citations_name_existing_documents_and_sections():
    problems = []
    n = 0
    for path, text in _texts():
        where = path.relative_to(ROOT)
        for m in CITATION.finditer(text):
            name, tail = m.group(1), m.group(2)
            if not (DOCS / f"{name}.md").is_file():
                problems.append(f"{where}: docs/{name}.md does not exist")
                continue
            have = _sections(name)
            for sec in SECTION.findall(tail):
                n += 1
                if sec not in have:
                    problems.append(f"{where}: docs/{name}.md has no section {sec}")
    assert not problems, "\n".join(problems)
    assert n >= 40, f"only {n} section citations found: is the citation pattern still the one the code uses?"


def test_nothing_cites_documents_outside_the_repository():
    problems = []
    for path, text in _texts():
        where = path.relative_to(ROOT)
        if path.parent == DOCS:
            continue  # the documents link to each other by file name
        if "../shared" in text:
            problems.append(f"{where}: cites ../shared")
        for m in BARE.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            problems.append(f"{where}:{line}: {m.group(0)} without docs/ (or a document that is not in docs/)")
    assert not problems, "\n".join(problems)


def test_markdown_links_between_documents_resolve():
    problems = []
    link = re.compile(r"\]\(([^)#\s]+\.md)(#[^)\s]+)?\)")
    for path in [ROOT / "README.md", ROOT / "benchmarks" / "README.md", *DOCS.glob("*.md")]:
        text = path.read_text(encoding="utf-8")
        for m in link.finditer(text):
            target = (path.parent / m.group(1)).resolve()
            if not target.is_file():
                problems.append(f"{path.relative_to(ROOT)}: link to missing {m.group(1)}")
                continue
            if m.group(2):
                headings = re.findall(r"^#+ (.+)$", target.read_text(encoding="utf-8"), re.MULTILINE)
                anchors = {_anchor(h) for h in headings}
                if m.group(2)[1:] not in anchors:
                    problems.append(f"{path.relative_to(ROOT)}: no heading for {m.group(1)}{m.group(2)}")
    assert not problems, "\n".join(problems)


def _anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces as dashes."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")
