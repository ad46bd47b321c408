"""Sphinx configuration of the swarm-cover-env documentation (built with -W: no warnings)."""

from __future__ import annotations

import importlib.metadata

project = "swarm-cover-env"
author = "swarm-cover-env developers"
release = importlib.metadata.version("swarm-cover-env")
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "README.md"]
html_theme = "furo"
html_title = f"swarm-cover-env {release}"
autosummary_generate = True
autosummary_imported_members = False
# a package's page documents what its modules define, not the names it re-exports (those are
# documented once, where they are defined)
autodoc_default_options = {
    "members": True,
    "undoc-members": True,
    "show-inheritance": True,
    "ignore-module-all": True,
}
autodoc_typehints = "description"
autodoc_member_order = "bysource"
# ray[rllib] pins gymnasium; the reference is built without it installed
autodoc_mock_imports = ["ray"]
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_ivar = False
myst_heading_anchors = 3


def _skip_class_data(app, what, name, obj, skip, options):
    """Class-level data (dataclass fields) is documented by the Attributes sections: skip it.

    ``undoc-members`` is on for the module-level constants that carry no docstring of their
    own; at class level it would document every field a second time.
    """
    if what in ("class", "exception") and not (
        callable(obj) or isinstance(obj, (property, classmethod, staticmethod))
    ):
        return True
    return None


CONSTANTS_PAGE = "api-constants.md"  # generated at every build (not in git)


def _write_constants_page(app):
    """One page with every exported module constant (``__all__`` entries that are data).

    autodoc documents a module's classes and functions on its page; its constants carry
    comments, not docstrings (autodoc would show their type's docstring), so they are
    listed here with their type and value, by module.
    """
    import importlib
    import inspect
    import pkgutil
    from pathlib import Path

    lines = ["# Constants", "", "Every constant the modules export, with its value.", ""]
    for package in ("swarm_cover_env", "baselines", "agents"):
        root = importlib.import_module(package)
        for info in pkgutil.walk_packages(root.__path__, prefix=f"{package}."):
            try:
                module = importlib.import_module(info.name)
            except ImportError:  # an optional framework (ray) missing
                continue
            names = [
                name
                for name in getattr(module, "__all__", ())
                if not (
                    inspect.isclass(getattr(module, name))
                    or inspect.isroutine(getattr(module, name))
                    or inspect.ismodule(getattr(module, name))
                )
            ]
            if not names:
                continue
            lines += [f"## {info.name}", "", "```{eval-rst}"]
            for name in names:
                value = getattr(module, name)
                shown = " ".join(repr(value).split())
                shown = shown if len(shown) <= 90 else shown[:87] + "..."
                lines += [
                    f".. py:data:: {info.name}.{name}",
                    f"   :type: {type(value).__name__}",
                    f"   :value: {shown}",
                    "",
                ]
            lines += ["```", ""]
    page = Path(app.srcdir) / CONSTANTS_PAGE
    text = "\n".join(lines)
    if not page.exists() or page.read_text() != text:
        page.write_text(text)


def setup(app):
    """Register the member filter and the constants page."""
    app.connect("autodoc-skip-member", _skip_class_data)
    app.connect("builder-inited", _write_constants_page)
