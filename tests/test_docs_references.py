"""Section references into the knee documents name sections that exist.

The case files, the code, the tests and the docs cite the knee user guide (docs/knee.md) and the
lab notebook (docs/knee_notebook.md) by section name, e.g. ``docs/knee_notebook.md "The snap at
90-95 deg"``; inside the two documents, ``section "..."`` cites the same document and
``notebook "..."`` the notebook. A citation matches a heading when, after normalising dashes,
degree signs, backticks, case and spaces, the heading starts with it; ``...`` in a citation
stands for any text. Citations are read up to the end of their line (comments wrap them).
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = {"knee.md": ROOT / "docs" / "knee.md", "knee_notebook.md": ROOT / "docs" / "knee_notebook.md"}
# a cited name may be broken over lines (in code: continued comments, whose "#" / "#:" markers
# are dropped by _unwrap); until the twenty-ninth session such citations were not checked
CITE = re.compile(r'docs/(knee|knee_notebook)\.md[ ,(]*"([^"]{1,200})"')
INNER = re.compile(r'\b(section|notebook) "([^"]{1,200})"')


def _unwrap(s: str) -> str:
    return re.sub(r"\n\s*(#:?\s*)?", " ", s)


def _norm(s: str) -> str:
    s = s.replace("–", "-").replace("—", "-").replace("°", " deg").replace("`", "")
    return re.sub(r"\s+", " ", s.lower()).strip()


def _headings(path: Path) -> list[str]:
    return [_norm(line.lstrip("#")) for line in path.read_text(encoding="utf-8").splitlines()
            if line.startswith("#")]


def _matches(citation: str, headings: list[str]) -> bool:
    parts = [_norm(p) for p in re.split(r"\.\.\.|…", _unwrap(citation))]
    for h in headings:
        if not h.startswith(parts[0]):
            continue
        pos = len(parts[0])
        for p in parts[1:]:
            pos = h.find(p, pos)
            if pos < 0:
                break
            pos += len(p)
        else:
            return True
    return False


def _sources() -> list[Path]:
    out = [ROOT / "README.md"]
    for sub in ("cases", "femuscle", "tests", "benchmarks", "docs"):
        out += [p for p in (ROOT / sub).rglob("*") if p.suffix in (".py", ".md", ".toml")]
    return out


def test_matching_rules():
    hs = [_norm("The snap at 90–95°, and the Newton budget (`[solver] max_iter = 600`)"),
          _norm("Speed: no heap allocation per element; line-search trials (nineteenth session)")]
    assert _matches("The snap at 90-95 deg", hs)
    assert _matches("Speed: no heap allocation per element ... (nineteenth session)", hs)
    assert not _matches("and the Newton budget", hs)  # a heading's start, not any part of it
    assert not _matches("Speed: no heap ... (twentieth session)", hs)
    # broken over lines (prose, or a continued comment in code), and the one-character ellipsis
    assert _matches("The snap at\n90-95 deg", hs)
    assert _matches("Speed: no heap allocation\n    # per element … (nineteenth session)", hs)
    assert not _matches("The snap at\n    # 95-100 deg", hs)


def test_both_documents_exist_with_headings():
    for path in DOCS.values():
        assert len(_headings(path)) >= 5, path


def test_every_cited_section_exists():
    heads = {name: _headings(path) for name, path in DOCS.items()}
    bad = []
    for src in _sources():
        text = src.read_text(encoding="utf-8", errors="replace")
        for m in CITE.finditer(text):
            if not _matches(m.group(2), heads[m.group(1) + ".md"]):
                bad.append(f"{src.relative_to(ROOT)}: docs/{m.group(1)}.md \"{m.group(2)}\"")
        if src.name in DOCS and src.parent.name == "docs":
            for m in INNER.finditer(text):
                target = "knee_notebook.md" if m.group(1) == "notebook" else src.name
                if not _matches(m.group(2), heads[target]):
                    bad.append(f"{src.relative_to(ROOT)}: {m.group(1)} \"{m.group(2)}\"")
    assert not bad, "citations of missing sections:\n" + "\n".join(bad)


@pytest.mark.parametrize("name", sorted(DOCS))
def test_the_readme_links_both_documents(name):
    assert f"docs/{name}" in (ROOT / "README.md").read_text(encoding="utf-8")
