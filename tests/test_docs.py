"""docs/method.md, the project's account of the method, against the code that cites it.

Docstrings, comments, tests and generated reports cite "docs/method.md section N" (or
"sections N-M", "sections N and M"): every cited section must exist as a heading ``## N.``,
nothing may cite a bare ``method.md`` (a file outside the repository), and every module path
and name the page's tables give must exist.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
DOC = ROOT / "docs" / "method.md"
CITING_DIRS = ("src", "tests", "benchmarks")

#: "docs/method.md section 6", "... sections 2-3", "... sections 7 and 8", "... sections 1-3, 10"
CITATION = re.compile(
    r"docs/method\.md`?\s+sections?\s+(\d+(?:\s*(?:-|,|and)\s*\d+)*)", re.IGNORECASE
)
#: a Markdown link to the page, and whether a section follows it
LINK = re.compile(r"\[`docs/method\.md`\]\(docs/method\.md\)(?=(\s+sections?\b)?)")
#: a "method.md" that is not "docs/method.md"
BARE = re.compile(r"(?<!docs/)\bmethod\.md")
#: a module path named on the page
MODULE_PATH = re.compile(r"src/epihome/[\w/]+\.py")
#: a definition of ``name`` in a module: def, class, or a module/class-level assignment
DEFINITION = r"^\s*(?:(?:async\s+)?def|class)\s+{0}\b|^\s*{0}\s*(?::[^=\n]*)?="


def _citing_files() -> list[Path]:
    files = [ROOT / "README.md"]
    for top in CITING_DIRS:
        for path in sorted((ROOT / top).rglob("*")):
            rel = path.relative_to(ROOT)
            if any(part.endswith(".egg-info") or part == "__pycache__" for part in rel.parts):
                continue
            if path.resolve() == Path(__file__).resolve():
                continue  # this file names the page and the patterns; it cites nothing
            if path.is_file() and path.suffix in (".py", ".md", ".txt", ".toml", ".cfg"):
                files.append(path)
    return files


def _doc_sections() -> set[int]:
    return {int(m) for m in re.findall(r"^## (\d+)\.", DOC.read_text(), flags=re.MULTILINE)}


def _cited_sections(spec: str) -> list[int]:
    """``"1-3, 10"`` -> ``[1, 2, 3, 10]``; ``"7 and 8"`` -> ``[7, 8]``."""
    numbers: list[int] = []
    for part in re.split(r"\s*(?:,|and)\s*", spec):
        lo, _, hi = part.partition("-")
        a = int(lo)
        b = int(hi) if hi else a
        numbers.extend(range(min(a, b), max(a, b) + 1))
    return numbers


def test_cited_spec_parser() -> None:
    assert _cited_sections("6") == [6]
    assert _cited_sections("2-3") == [2, 3]
    assert _cited_sections("7 and 8") == [7, 8]
    assert _cited_sections("1-3, 10") == [1, 2, 3, 10]


def test_doc_has_sections_1_to_13() -> None:
    assert DOC.is_file(), "docs/method.md is missing"
    assert _doc_sections() >= set(range(1, 14))


def test_every_citation_names_an_existing_section() -> None:
    sections = _doc_sections()
    bad, found = [], 0
    for path in _citing_files():
        for lineno, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            where = f"{path.relative_to(ROOT)}:{lineno}"
            # a Markdown link to the page ([`docs/method.md`](docs/method.md)) is one citation
            # if a section follows it, and a plain link to the whole page if none does
            line = LINK.sub(lambda m: "docs/method.md" if m.group(1) else "", line)
            hits = list(CITATION.finditer(line))
            if line.count("docs/method.md") != len(hits):
                bad.append(f"{where}: a docs/method.md citation without a section on its line")
            for m in hits:
                found += 1
                missing = [n for n in _cited_sections(m.group(1)) if n not in sections]
                if missing:
                    bad.append(f"{where}: {m.group(0)!r} cites missing section(s) {missing}")
    assert found > 0, "no citation of docs/method.md found: is the pattern right?"
    assert not bad, "\n".join(bad)


def test_no_bare_method_md() -> None:
    bad = []
    for path in _citing_files():
        for lineno, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if BARE.search(line):
                bad.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()}")
    assert not bad, "cite docs/method.md (the project's file), not method.md:\n" + "\n".join(bad)


def test_module_paths_in_doc_exist() -> None:
    paths = set(MODULE_PATH.findall(DOC.read_text()))
    assert paths, "docs/method.md names no module"
    missing = sorted(p for p in paths if not (ROOT / p).is_file())
    assert not missing, f"docs/method.md names modules that do not exist: {missing}"


def _table_rows() -> list[tuple[str, list[str]]]:
    """``(module path, [names])`` of every table row with a module path in its second cell."""
    rows = []
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 3 or not MODULE_PATH.fullmatch(cells[1].strip("`")):
            continue
        rows.append((cells[1].strip("`"), re.findall(r"`([A-Za-z_][\w.]*)`", cells[2])))
    return rows


def test_table_has_rows() -> None:
    assert len(_table_rows()) >= 20


@pytest.mark.parametrize("module, names", _table_rows(), ids=[m for m, _ in _table_rows()])
def test_names_in_table_are_defined(module: str, names: list[str]) -> None:
    path = ROOT / module
    if not path.is_file():
        pytest.fail(f"{module} does not exist")
    source = path.read_text()
    for name in names:
        for part in name.split("."):
            pattern = DEFINITION.format(re.escape(part))
            assert re.search(pattern, source, flags=re.MULTILINE), f"{name} not defined in {module}"
