"""The repository stands alone: it states its design in its own docs and links only to itself.

No file refers to documents that a clone does not have (the external design contract and its
list of the paper's errata, or the directory beside the checkout that held them), nor to the
work sessions that produced it; every relative link of the docs and the README resolves.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

OUTSIDE_REFERENCES = re.compile(
    r"DESIGN\s*\.md|DESIGN\s+section|ERRATA\s*\.md|\.\./shared|\bsession[\s-]*\d",
    re.IGNORECASE,
)
"""What no file of the project may say (a session number may wrap onto the next line)."""

MARKDOWN_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
"""Inline Markdown links and images; group 1 is the target."""

DOC_MENTION = re.compile(r"(?<![\w./-])docs/[\w.-]+\.md\b")
"""A plain mention of a doc by its path from the repository's root (``docs/api.md``)."""


def _project_files() -> list[Path]:
    """Tracked files plus new ones not ignored (they are on their way into the repository)."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
                         cwd=ROOT, capture_output=True, check=True).stdout
    return [ROOT / name for name in out.decode().split("\0") if name]


def _text(path: Path) -> str | None:
    """The file's text, or None for a missing, binary or non-UTF-8 file."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    if b"\0" in data:
        return None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return None


def _line_of(text: str, index: int) -> int:
    return text.count("\n", 0, index) + 1


def test_no_file_refers_to_outside_documents_or_work_sessions() -> None:
    offenders = []
    for path in _project_files():
        text = _text(path)
        if text is None:
            continue
        for match in OUTSIDE_REFERENCES.finditer(text):
            found = " ".join(match.group(0).split())
            offenders.append(f"{path.relative_to(ROOT)}:{_line_of(text, match.start())}: {found}")
    assert offenders == [], "\n".join(offenders)


def _docs() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_every_relative_link_of_the_docs_points_at_a_file() -> None:
    broken = []
    for doc in _docs():
        text = doc.read_text(encoding="utf-8")
        for match in MARKDOWN_LINK.finditer(text):
            target = match.group(1)
            if re.match(r"[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
                continue  # a URL (http:, mailto:) or an anchor on the same page
            path = target.split("#", 1)[0].split("?", 1)[0]
            if not (doc.parent / path).exists():
                broken.append(f"{doc.relative_to(ROOT)}:{_line_of(text, match.start())}: {target}")
    assert broken == [], "\n".join(broken)


def test_every_doc_named_by_its_path_exists() -> None:
    missing = []
    for doc in _docs():
        text = doc.read_text(encoding="utf-8")
        for match in DOC_MENTION.finditer(text):
            if not (ROOT / match.group(0)).exists():
                missing.append(f"{doc.relative_to(ROOT)}:{_line_of(text, match.start())}: "
                               f"{match.group(0)}")
    assert missing == [], "\n".join(missing)


def test_the_link_check_sees_links() -> None:
    # the pattern must find the links of this page, or the test above would pass on nothing
    targets = MARKDOWN_LINK.findall((ROOT / "docs" / "architecture.md").read_text())
    assert "controller.md" in targets
    assert "benchmarks.md" in targets
