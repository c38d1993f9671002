"""Sphinx configuration of the sb3-tempo documentation.

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (``pip install -e ".[docs]"``).
"""

from __future__ import annotations

import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS.parent))  # the checkout's sb3_tempo, also without an install

import sb3_tempo  # noqa: E402

project = "sb3-tempo"
author = "sb3-tempo maintainers"
copyright = "2026, sb3-tempo maintainers"
release = sb3_tempo.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinx_copybutton",
    "apiref",  # docs/_ext/apiref.py: writes api/*.rst from the package's __all__
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
napoleon_google_docstring = False
napoleon_numpy_docstring = False

html_theme = "furo"
html_title = f"sb3-tempo {release}"
copybutton_prompt_text = r"\$ "
copybutton_prompt_is_regexp = True
