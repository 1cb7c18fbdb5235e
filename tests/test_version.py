"""``smppi_gym.__version__`` is the installed distribution's version, which pyproject.toml sets and
CHANGELOG.md describes."""

from __future__ import annotations

import importlib
import importlib.metadata
import re
import sys
from pathlib import Path

import pytest

import smppi_gym

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def test_version_is_the_package_metadata() -> None:
    assert smppi_gym.__version__ == importlib.metadata.version("smppi-gym")


def test_version_follows_the_metadata_not_a_literal(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(importlib.metadata, "version", lambda name: f"{name} 9.9.9")
    try:
        assert importlib.reload(smppi_gym).__version__ == "smppi-gym 9.9.9"
    finally:
        monkeypatch.undo()
        importlib.reload(smppi_gym)
    assert smppi_gym.__version__ == importlib.metadata.version("smppi-gym")


def test_version_is_pyprojects_and_has_a_changelog_entry() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert smppi_gym.__version__ == project["version"]
    changelog = (ROOT / "CHANGELOG.md").read_text(encoding="utf-8")
    headings = re.findall(r"^## \[([^\]]+)\]", changelog, flags=re.MULTILINE)
    assert headings[0] == "Unreleased"
    assert smppi_gym.__version__ in headings
