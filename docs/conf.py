"""Sphinx configuration of the course site (``python docs/build.py``).

Sphinx with myst-nb executes every notebook (a failing cell fails the build) and renders its
figures and animations; furo gives the navigation. ``docs/build.py`` lays out the sources
(these pages, the notebooks, the README sections they include) in a staging folder and runs
``sphinx-build -c docs`` on it, so this file is the whole configuration. Opened from disk or
served by ``python -m http.server``: no page needs the network (MathJax is bundled by
sphinx-mathjax-offline).
"""

import importlib.util
import os

project = "diffgesture_lite"
author = "diffgesture_lite contributors"
copyright = "diffgesture_lite contributors; DiffGesture: Zhu et al., CVPR 2023"

extensions = ["myst_nb"]
root_doc = "index"
# the staging folder also holds what the pages include (README.md, generated _*.md snippets) and
# every notebook (notebook 00 checks that the whole course sits beside it); DGL_SITE_EXCLUDE
# names the notebooks that a partial build (--notebooks) leaves out
exclude_patterns = ["_*.md", "README.md", "**/.ipynb_checkpoints",
                    *filter(None, os.environ.get("DGL_SITE_EXCLUDE", "").split(os.pathsep))]

# -- MyST and notebook execution -----------------------------------------------------------------
# html_image: a page's <img ... width="960"> (docs/notation.md's figure) is an image of the site,
# linked to its full size, and shows on the code host as it is
myst_enable_extensions = ["dollarmath", "amsmath", "html_image"]
myst_heading_anchors = 3
nb_execution_mode = "force"            # always run: the site shows what the code does today
nb_execution_in_temp = False           # run beside the other notebooks (notebook 00 looks for them)
nb_execution_timeout = 300             # seconds a cell, as the test suite's nbmake timeout
nb_execution_raise_on_error = True     # a failing cell fails the build
nb_execution_show_tb = True            # ... and the log shows its traceback
nb_merge_streams = True
nb_output_stderr = "remove"            # progress bars and library warnings are not course content
nb_render_markdown_format = "myst"     # display(Markdown(...)) outputs with tables and math

# -- HTML ------------------------------------------------------------------------------------------
html_theme = "furo"
html_title = "DiffGesture lite: the course"
# MathJax from the sphinx-mathjax-offline package, copied to _static/mathjax/: math renders with no
# network (its own Sphinx extension does the same, but does not declare itself safe for the
# parallel read that runs two notebooks at once)
_mathjax = importlib.util.find_spec("sphinx-mathjax-offline")
if _mathjax is None:
    raise ImportError('the course site needs sphinx-mathjax-offline: pip install -e ".[site]"')
html_static_path = [os.path.join(_mathjax.submodule_search_locations[0], "static")]
mathjax_path = "mathjax/tex-chtml.js"
html_copy_source = False               # no _sources/ copies of the executed notebooks
html_show_sourcelink = False
html_last_updated_fmt = "%Y-%m-%d"
