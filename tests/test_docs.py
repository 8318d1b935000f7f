"""The docs stand on their own: every repository file they name exists, and none points outside it."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TOP = ("grid/", "agents/", "coordinator/", "aquifer/", "tests/", "benchmarks/", "docs/", "examples/", ".ci/")
_REF = re.compile(r"`([A-Za-z0-9_./-]+)`|\]\(([^)#\s]+)\)")


def _docs() -> list[Path]:
    return [REPO / "README.md", REPO / "CHANGELOG.md", *sorted((REPO / "docs").glob("*.md"))]


def test_every_repository_path_named_in_the_docs_exists():
    missing = []
    for doc in _docs():
        if not doc.exists():
            continue
        for mo in _REF.finditer(doc.read_text()):
            ref = mo.group(1) or mo.group(2)
            if ref.startswith(("http://", "https://", "mailto:")):
                continue
            target = (doc.parent / ref) if mo.group(2) else REPO / ref
            is_file = "." in ref.rsplit("/", 1)[-1] or ref.endswith("/")  # not a Rerun entity path
            if mo.group(2) or (ref.startswith(TOP) and is_file):
                if "*" not in ref and "<" not in ref and not target.exists():
                    missing.append(f"{doc.relative_to(REPO)}: {ref}")
    assert missing == []


def test_no_doc_points_outside_the_repository():
    """No link leaves the repository (``../`` from the repository root, or an absolute path)."""
    outside = []
    for doc in _docs():
        if not doc.exists():
            continue
        for mo in _REF.finditer(doc.read_text()):
            ref = mo.group(1) or mo.group(2)
            base = doc.parent if mo.group(2) else REPO
            absolute = ref.startswith("/") and (
                mo.group(2) or ref.split("/")[1] in ("home", "work", "tmp", "opt", "root")
            )
            if absolute or (ref.startswith("..") and not (base / ref).resolve().is_relative_to(REPO)):
                if not ref.startswith("../lib"):  # libmf6 beside the mf6 executable, not a repository path
                    outside.append(f"{doc.relative_to(REPO)}: {ref}")
    assert outside == []
