"""Sphinx configuration of the smppi-gym documentation (furo theme, markdown pages via MyST).

Build: ``sphinx-build -W --keep-going -b html docs <out>`` (needs the ``docs`` extra). The API
pages are generated into ``docs/api/`` at build time (git-ignored).
"""

from __future__ import annotations

import re
from typing import Any

import smppi_gym

project = "smppi-gym"
author = "smppi-gym contributors"
copyright = "2026, smppi-gym contributors"
release = smppi_gym.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
templates_path = ["_templates"]
# Three result tables have no heading of their own, so they cannot be pages:
# pendulum_v2_failures.md, pendulum_v2_tuning_grid.md and compare_pendulum_table.md include them
# under a title.
exclude_patterns = [
    "_build",
    "results/pendulum_v2/failures.md",
    "results/pendulum_v2/tuning_grid.md",
    "results/compare_pendulum/table.md",
]
# The other tables the studies write start at a level-3 heading (they are made to sit inside a
# report); as pages of their own that is expected, not a mistake.
# A signature's type names are looked up by their short name: the kart layout's ``Segment`` and
# the vehicle data's ``Segment`` share one, and Sphinx warns (ref.python) that it picked one.
suppress_warnings = ["myst.header", "ref.python"]

myst_enable_extensions = ["dollarmath", "colon_fence", "deflist"]
# Headings down to ### get anchors, so pages can link to sections ("page.md#a-heading").
myst_heading_anchors = 3

autosummary_generate = True
# Each object is documented once, in the module that defines it (packages re-export names in
# their __all__; documenting them there too would make every cross-reference ambiguous).
autodoc_default_options = {"members": True, "show-inheritance": True, "ignore-module-all": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
# gymnasium's own docstrings (inherited by reset/step) are written for its site, not ours.
autodoc_inherit_docstrings = False
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_ivar = True  # "Attributes:" of a NamedTuple would otherwise document fields twice

html_theme = "furo"
html_title = f"smppi-gym {release}"

_LITERAL = re.compile(r"(``.*?``)")


def _escape_bars(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """Docstrings write absolute values and norms as ``|x|``, which reStructuredText reads as a
    substitution (or, at a line's start, a line block): escape each bar outside ``literals``."""
    for i, line in enumerate(lines):
        parts = _LITERAL.split(line)
        lines[i] = "".join(
            part if part.startswith("``") else part.replace("|", "\\|") for part in parts
        )


def setup(app: Any) -> None:
    app.connect("autodoc-process-docstring", _escape_bars)
