"""Sphinx configuration of the hybrid_inverter documentation site.

Build (from the repository root; a warning is an error, a broken reference too):

    python -m sphinx -n -W --keep-going -b html docs/source docs/_build/html

The sources are Markdown (myst-parser); the API reference is generated from the
docstrings (autodoc + autosummary, recursive over the package, so it follows the package's
layout by itself); the CLI reference from the argparse parser (sphinx-argparse); the gallery
by running examples/ (sphinx-gallery), each example writing into a temporary folder; the
parameter table from ``hybrid_inverter.model.params.PARAMETERS`` (docs/source/_ext/hi_tables.py).
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import re
import sys
import types
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent.parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(ROOT))  # the package from the checkout, installed or not

os.environ.setdefault("CI", "1")  # no progress bars in the examples' output
os.environ.setdefault("MPLBACKEND", "Agg")

import hybrid_inverter  # noqa: E402

# ``hybrid_inverter.__main__`` runs the command line when imported (with Sphinx's own
# arguments): autosummary, which imports every module it lists, gets a stand-in it skips.
_main = types.ModuleType("hybrid_inverter.__main__")
_main.__sphinx_mock__ = True
sys.modules["hybrid_inverter.__main__"] = _main

# Every module imported now: a module that fails to import fails the build here, with
# its own traceback, rather than as a missing page of the API reference.
for _module in pkgutil.walk_packages(hybrid_inverter.__path__, "hybrid_inverter."):
    if not _module.name.endswith("__main__"):
        importlib.import_module(_module.name)

project = "hybrid_inverter"
author = "the hybrid_inverter developers"
copyright = "the hybrid_inverter developers, MIT licence"
release = version = hybrid_inverter.__version__

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinxarg.ext",
    "sphinx_gallery.gen_gallery",
    "hi_tables",
    "hi_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "gallery/*.ipynb",
                    "gallery/*.py", "gallery/*.zip", "gallery/*.json"]
templates_path = ["_templates"]
smartquotes = False  # "--json" stays two hyphens, 'the plant's' a straight quote

# ---- Markdown (myst-parser)
myst_enable_extensions = ["colon_fence", "deflist", "dollarmath"]
myst_heading_anchors = 4  # [text](page.md#a-heading) works here and on GitHub alike

# ---- strict cross-references (-n): the project's own names must resolve.  Third-party
# types in signatures (numpy, jax, xarray, ...) are not linked: intersphinx would need the
# network at build time, which CI does not promise.
nitpicky = True
nitpick_ignore_regex = [
    (r"py:.*", r"(np|numpy|jnp|jax|xr|xarray|pd|pandas|scipy|cp|cvxpy|zarr|numba|plt"
               r"|matplotlib|mpl|dask|distributed|argparse|pathlib|os|typing|collections"
               r"|dataclasses|enum|concurrent|logging|io|json|re|types)(\..*)?"),
    (r"py:.*", r"(Path|PathLike|Any|Callable|Iterable|Iterator|Mapping|Sequence|ArrayLike"
               r"|NDArray|Array|Dataset|DataArray|DataFrame|Figure|Axes|Self|Literal|TextIO"
               r"|IO|Namespace|ArgumentParser|Enum|IntEnum|Generator|Hashable|Protocol"
               r"|NamedTuple|Union|Optional|TypeVar|Callback|Client|Future|Executor)"),
    # private names (a leading underscore) are not documented, so not linked either
    (r"py:.*", r"(.*\.)?_[A-Za-z0-9].*"),
    # module constants that docstrings name but that have no #: comment, so autodoc does
    # not document them (give one a #: comment and remove it here)
    (r"py:data", r"(.*\.)?(FIT_ROWS|LOAD_NAMES)"),
    (r"py:class", r"(optional|array|array-like|array_like|callable|tuple|list|dict|str"
                  r"|int|float|bool|None|function|object|bytes|complex|type)(\b.*)?"),
]

# ---- API reference from the docstrings (Google style: Args:, Returns:, Raises:)
autosummary_generate = True
autosummary_imported_members = False
autosummary_ignore_module_all = True  # a module's members: what it defines
autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True  # a dataclass's "Attributes:" as fields: autodoc lists the members

# ---- the gallery: every script of examples/, run, its figures shown (the hooks, named
# by string so that the configuration stays cacheable: docs/source/_ext/hi_gallery.py)
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "gallery",
    "filename_pattern": r".*\.py$",  # run every example
    "reset_argv": "hi_gallery.example_argv",
    "image_scrapers": ("hi_gallery.example_images",),
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "show_memory": False,
    "write_computation_times": False,
    "line_numbers": False,
}

# ---- HTML
html_theme = "pydata_sphinx_theme"
html_title = f"hybrid_inverter {version}"
html_static_path = []
html_show_sourcelink = False
html_theme_options = {
    "navigation_depth": 3,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_context = {"default_mode": "light"}
# pages without subpages: no empty section navigation on the left
html_sidebars = {page: [] for page in (
    "index", "getting_started", "reproduce", "theory", "performance", "safety", "validation",
    "developer", "extend", "api", "reference/cli", "reference/parameters")}


# ---- the docstrings are written to be read as plain text too: |x| is an absolute value,
# not an rST substitution, and an indented block after a paragraph is an example, shown
# as written.  These rules make docutils read them so (the source stays as it is); a
# period inside ``a literal`` does not end autosummary's one-sentence summary, and a role
# broken across two lines after a dot is joined.
_LITERAL = re.compile(r"(``.+?``)")
_BROKEN_ROLE = re.compile(r"(:[a-z]+:`[^`\s]*\.)\n\s*")


def _plain_text_docstring(app, what, name, obj, options, lines):
    lines[:] = _BROKEN_ROLE.sub(r"\1", "\n".join(lines)).split("\n")
    fixed: list[str] = []
    in_literal_block = False
    for i, line in enumerate(lines):
        indent = len(line) - len(line.lstrip())
        if line.strip() and indent == 0:
            in_literal_block = line.rstrip().endswith("::")
        elif line.strip() and indent >= 4 and i > 0 and not lines[i - 1].strip() \
                and not in_literal_block:
            before = next((x for x in reversed(lines[:i]) if x.strip()), "")
            if not before.startswith((" ", ":", "..", "* ", "- ")) \
                    and not before.rstrip().endswith("::"):
                fixed += ["::", ""]
            in_literal_block = True
        if not in_literal_block:
            line = "".join(part.replace(". ", ".\u2060 ") if part.startswith("``")
                           else part.replace("|", r"\|") for part in _LITERAL.split(line))
        fixed.append(line)
    lines[:] = fixed


def _short_reference(app, env, node, contnode):
    """A docstring's short name (``:func:`simulate```, ``:data:`PARAMETERS```,
    ``program.finish``) links to the one documented object whose full name ends with it
    and whose type the role names; none or several: the reference stays missing (and the
    strict build fails on it)."""
    from sphinx.util.nodes import make_refnode

    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip(".~")
    domain = env.get_domain("py")
    types = set(domain.objtypes_for_role(node["reftype"]) or ())
    found = [(name, obj) for name, obj in domain.objects.items()
             if name.endswith("." + target) and obj.objtype in types]
    if len(found) != 1:
        return None
    name, obj = found[0]
    return make_refnode(app.builder, node["refdoc"], obj.docname, obj.node_id, contnode, name)


def setup(app):
    app.connect("missing-reference", _short_reference)
    # napoleon reads a data, attribute or property docstring "Words: more words" as "type:
    # description" (Google style); here such docstrings are sentences (#: comments), so
    # napoleon sees only modules, classes, functions, methods and properties.
    from sphinx.ext.napoleon import _process_docstring

    for listener in list(app.events.listeners["autodoc-process-docstring"]):
        if listener.handler is _process_docstring:
            app.disconnect(listener.id)

    def napoleon_but_data(app, what, name, obj, options, lines):
        if what not in ("data", "attribute", "property"):
            _process_docstring(app, what, name, obj, options, lines)

    app.connect("autodoc-process-docstring", napoleon_but_data)
    app.connect("autodoc-process-docstring", _plain_text_docstring)
