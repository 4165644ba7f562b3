"""Sphinx configuration of the sb3_pixgoal docs (built with -W: every warning is an error)."""

import os
import sys

sys.path.insert(0, os.path.abspath(".."))
os.environ.setdefault("MUJOCO_GL", "egl")

project = "sb3_pixgoal"
author = "sb3_pixgoal developers"
with open(os.path.join(os.path.dirname(__file__), "..", "sb3_pixgoal", "version.txt")) as file_handler:
    release = file_handler.read().strip()

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.viewcode"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
myst_heading_anchors = 3
autodoc_member_order = "bysource"
autodoc_typehints = "description"
exclude_patterns = ["_build"]
html_theme = "sphinx_rtd_theme"
html_static_path = ["_static"]
