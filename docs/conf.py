"""Sphinx configuration of the stl_pi2_ros documentation site.

Build it with ``pip install -e '.[docs]' && sphinx-build -W -b html docs docs/_build/html``
(warnings are errors). The pages are the Markdown files of this folder (myst-parser); the API
reference is generated from the numpydoc docstrings of the rclpy-free packages (``api.md``).
"""

from __future__ import annotations

import sys
from pathlib import Path

# Document the checkout this folder belongs to, installed or not (another checkout may be the
# one installed); rosdoc2 execs this file from a folder of its own, and then the package must
# be importable (installed).
ROOT = Path(__file__).resolve().parents[1]
if (ROOT / "stl_pi2_ros" / "__init__.py").is_file():
    sys.path.insert(0, str(ROOT))

from stl_pi2_ros import __version__  # noqa: E402

project = "stl_pi2_ros"
author = "stl_pi2_ros maintainers"
copyright = "stl_pi2_ros maintainers"
release = __version__
version = __version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}   # .rst: autosummary's stubs
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# --- Markdown (myst-parser) -------------------------------------------------------------------
# GitHub's slugs, so that a link such as ``graph.md#several-hosts`` works on GitHub and here
# (test/test_docs.py checks the same anchors without Sphinx).
myst_heading_anchors = 4
myst_heading_slug_func = "github"
myst_enable_extensions = ["dollarmath", "colon_fence"]
suppress_warnings = []

# --- API reference (autodoc, autosummary, numpydoc) -------------------------------------------
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False}
autodoc_typehints = "none"              # the numpydoc sections carry the types
autodoc_member_order = "bysource"
# the documented packages are rclpy-free; nothing ROS is imported (nodes/ is not documented)
autodoc_mock_imports = ["rclpy"]
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()
numpydoc_xref_param_type = False

# --- HTML ------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"stl_pi2_ros {__version__}"
html_static_path: list[str] = []
# rosdoc2 (docs/testing.md) execs this file inside its own conf.py: keep this theme
rosdoc2_settings = {"override_theme": False}
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
