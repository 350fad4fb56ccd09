"""CITATION.cff is valid YAML with the structure of CFF 1.2.0, and says what pyproject.toml and the docs say."""

from __future__ import annotations

import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]

#: The top-level keys CFF 1.2.0 allows, and those it requires (schema 1.2.0).
CFF_KEYS = {"abstract", "authors", "cff-version", "commit", "contact", "date-released", "doi", "identifiers",
            "keywords", "license", "license-url", "message", "preferred-citation", "references", "repository",
            "repository-artifact", "repository-code", "title", "type", "url", "version"}
CFF_REQUIRED = {"authors", "cff-version", "message", "title"}


def _cff() -> dict:
    return yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def _valid_authors(authors) -> bool:
    """Non-empty; each a person (family-names) or an entity (name), with string values."""
    return (isinstance(authors, list) and bool(authors)
            and all(isinstance(a, dict) and ("family-names" in a or "name" in a)
                    and all(isinstance(v, str) and v for v in a.values()) for a in authors))


def test_citation_has_the_structure_of_cff_1_2_0():
    cff = _cff()
    assert isinstance(cff, dict)
    assert cff["cff-version"] == "1.2.0"
    assert set(cff) <= CFF_KEYS and CFF_REQUIRED <= set(cff)
    assert cff["type"] == "software"
    assert _valid_authors(cff["authors"])
    refs = cff.get("references", []) + ([cff["preferred-citation"]] if "preferred-citation" in cff else [])
    assert refs
    for ref in refs:
        assert {"type", "title", "authors"} <= set(ref) and _valid_authors(ref["authors"])


def test_citation_version_licence_and_name_are_pyprojects():
    cff, project = _cff(), _project()
    assert cff["version"] == project["version"]
    assert cff["license"] == project["license"]
    assert cff["title"] == project["name"]


def test_cited_paper_is_the_one_readme_and_conventions_name():
    titles = {ref["title"] for ref in _cff()["references"]}
    for doc in ("README.md", "docs/conventions.md"):
        text = " ".join((ROOT / doc).read_text(encoding="utf-8").split())  # a title may wrap
        assert any(f"*{t}*" in text for t in titles), doc
