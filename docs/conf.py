"""Sphinx configuration of the torchrl-teleop documentation site (``make docs``).

The API reference is generated from the docstrings (autodoc and autosummary, one page per
public object, see docs/api/); the pages of docs/*.md and the README are read by
myst-parser; the tutorials under docs/gallery_src/ are executed by sphinx-gallery at small
sizes and written to docs/tutorials/ (generated, not committed).
"""

import os
import re
from pathlib import Path

# Headless MuJoCo for the tutorials that touch the simulator; matplotlib without a display;
# torchrl's INFO lines (storage initialised, ...) kept out of the tutorials' printed output.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("MPLBACKEND", "agg")
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")

import torchrl_teleop  # noqa: E402

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent

project = "torchrl-teleop"
author = "torchrl-teleop contributors"
copyright = "torchrl-teleop contributors"
release = version = torchrl_teleop.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = ["_build", "gallery_src", "tutorials/*.md", "**/*.ipynb"]

# -- warnings ----------------------------------------------------------------------------
# `make docs` builds with -W --keep-going: every warning fails the build. nitpicky makes an
# unresolved cross-reference a warning too, except for the names of other packages
# (no intersphinx inventory can be fetched at build time), listed here by package.
nitpicky = True
_EXTERNAL = ("torch", "tensordict", "torchrl", "numpy", "np", "gymnasium", "gym", "mujoco", "omegaconf", "hydra",
             "matplotlib", "ray", "wandb", "dm_control", "submitit")
# the standard library's modules that the signatures and docstrings name
_STDLIB = ("pathlib", "collections", "os", "typing", "secrets", "dataclasses", "multiprocessing", "socket",
           "enum", "threading", "argparse", "json", "hashlib", "io", "subprocess", "contextlib", "types")
nitpick_ignore_regex = [
    (r"py:.*", rf"({'|'.join(_EXTERNAL + _STDLIB)})(\..+)?"),
    # private names (``_act``, ``agent._Controller``) have no page by design
    (r"py:.*", r"([\w.]+\.)?_[A-Za-z]\w*(\.\w+)*"),
]
# names of other packages that signatures give unqualified (string annotations)
nitpick_ignore = [("py:class", name) for name in (
    "NestedKey", "TensorSpec", "TensorDictBase", "Tensor", "nn.Module", "ProbabilisticTensorDictSequential",
    "TensorDictModule", "TensorDictParams",
)]

# -- autodoc -----------------------------------------------------------------------------
autosummary_generate = True
autosummary_generate_overwrite = True
autosummary_ignore_module_all = False
# undoc-members for the fields of dataclasses and the class attributes; a method or property
# without a docstring of its own is left out (see _skip_undocumented_routines below).
autodoc_default_options = {"members": True, "undoc-members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
# A method that overrides torchrl's without a docstring of its own is not documented with
# torchrl's text: the reference shows this project's documentation.
autodoc_inherit_docstrings = False
autodoc_typehints = "signature"
autoclass_content = "both"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
# Argument types stay as written ("int, optional", "sequence of NestedKey"): prose, not
# cross-references to resolve.
napoleon_use_param = False
napoleon_use_keyword = False
add_module_names = True
python_use_unqualified_type_names = True

# -- MyST (docs/*.md and the README) ------------------------------------------------------
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 4

# -- sphinx-gallery ------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": ["gallery_src"],
    "gallery_dirs": ["tutorials"],
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "show_memory": False,
    "min_reported_time": 1,
    "line_numbers": False,
}

# -- HTML --------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"torchrl-teleop {release}"
html_static_path = ["_static"]
html_favicon = "_static/favicon.svg"
html_show_sourcelink = False
html_theme_options = {"navigation_with_keys": True}


# -- local extension -------------------------------------------------------------------
# What the build needs beyond the configuration above:
#
# - the reference's page of each object (autosummary's ``:toctree:``, one page per public
#   name) is linked from its table and left out of the navigation: furo lays the whole
#   navigation out on every page, which for some 300 object pages would make the navigation
#   cost most of the build (the templates mark the pages ``:orphan:``);
# - a reference to any importable path of a documented object resolves to its page: a
#   docstring in ``torchrl_teleop.link.launcher`` may write :func:`run_live` for the
#   function documented as ``torchrl_teleop.link.run_live``;
# - a private base class of this project (``_common.EnvStatefulTransform``) is shown as its
#   public bases;
# - a Markdown link to a file of the repository outside the site (the README's links into
#   results/, CONTRIBUTING.md) keeps its text without a link: the site cannot serve the
#   file. A link to a file that does not exist still fails the build;
# - napoleon reads the docstrings of classes, functions and modules (Args:, Returns:,
#   Example:), not those of attributes and properties, whose first line is prose ("The
#   updates made so far: ...") that it would take for a type;
# - undocumented methods and properties are left out (fields and attributes stay);
# - a dataclass's signature is given as Python (see _dataclass_signature);
# - a constant that a package exports from one of its modules (``torchrl_teleop.envs.OBS_DIM``)
#   is documented with the ``#:`` comment of that module, never with its type's docstring.

import importlib  # noqa: E402
import inspect  # noqa: E402

from docutils import nodes  # noqa: E402
from sphinx.transforms.post_transforms import SphinxPostTransform  # noqa: E402


def _import(path):
    """The object at the dotted ``path`` (a module, then attributes), or None."""
    parts = path.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except Exception:  # not a module (or not importable): try a shorter prefix
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        return obj
    return None


def _defined_in(obj):
    """The module that defines ``obj`` (a property's getter's), or None."""
    obj = getattr(obj, "fget", obj)
    return getattr(obj, "__module__", None)


def _documented(env):
    """(id of every documented class, function and module -> its documented name,
    last part of every documented name -> the documented names)."""
    objects = env.domaindata["py"]["objects"]
    cache = getattr(env, "_teleop_documented", None)
    if cache is None or cache[0] != len(objects):
        by_id, by_last = {}, {}
        for name in sorted(objects, key=len, reverse=True):
            by_last.setdefault(name.rpartition(".")[2], []).append(name)
            obj = _import(name)
            if inspect.isclass(obj) or inspect.isfunction(obj) or inspect.ismodule(obj):
                by_id[id(obj)] = name
        cache = (len(objects), by_id, by_last)
        env._teleop_documented = cache
    return cache[1], cache[2]


def _alias(env, node):
    """The documented name that a Python reference means; "" for an object of another
    package (shown without a link); None when nothing matches."""
    objects = env.domaindata["py"]["objects"]
    target = node["reftarget"].lstrip(".~")
    contexts = []
    module, cls = node.get("py:module"), node.get("py:class")
    if module:
        contexts += [f"{module}.{cls}"] if cls else []
        contexts.append(module)
    # the module that defines the documented object whose docstring holds the reference
    # (``torchrl_teleop.link.model`` for ``torchrl_teleop.link.in_process_transforms``)
    found = re.search(r"docstring of ([\w.]+)", node.source or "")
    if found:
        owner = _import(found.group(1))
        home = _defined_in(owner) if not inspect.ismodule(owner) else found.group(1)
        if home:
            contexts += [f"{home}.{getattr(owner, '__qualname__', '')}".rstrip("."), home]
    candidates = []
    for ctx in contexts:
        parts = ctx.split(".")
        candidates += [".".join(parts[:i] + [target]) for i in range(len(parts), 0, -1)]
    candidates.append(target)
    by_id, by_last = _documented(env)
    external = False
    for cand in dict.fromkeys(candidates):
        obj = _import(cand)
        if obj is None:
            continue
        if id(obj) in by_id:
            return by_id[id(obj)]
        owner_path, _, last = cand.rpartition(".")
        owner = _import(owner_path) if owner_path else None
        if owner is not None and id(owner) in by_id and f"{by_id[id(owner)]}.{last}" in objects:
            return f"{by_id[id(owner)]}.{last}"
        # a constant exported under another path: the same object under the same name
        same = [name for name in by_last.get(last, ()) if _import(name) is obj]
        if len(same) == 1:
            return same[0]
        home = _defined_in(obj) or ""
        external = external or (home.split(".")[0] in _EXTERNAL and not home.startswith("torchrl_teleop"))
    # the one documented name that ends with the target (``AlgorithmSpec.loss``)
    ends = [name for name in by_last.get(target.rpartition(".")[2], ()) if name.endswith("." + target)]
    if len(ends) == 1:
        return ends[0]
    return "" if external else None


def _resolve_alias(app, env, node, contnode):
    if node.get("refdomain") != "py":
        return None
    name = _alias(env, node)
    if name == "":
        return contnode  # another package's object: its name, without a link
    if name is None or name == node["reftarget"]:
        return None
    return env.get_domain("py").resolve_xref(env, node["refdoc"], app.builder, "obj", name, node, contnode)


def _public_bases(app, name, obj, options, bases):
    def public(base):
        # this project's private classes only: another package's base is shown as it is
        # (torchrl's Transform lives in torchrl.envs.transforms._base)
        parts = base.__module__.split(".") + base.__qualname__.split(".")
        if parts[0] != "torchrl_teleop" or not any(p.startswith("_") and not p.startswith("__") for p in parts):
            return [base]
        return [b for parent in base.__bases__ for b in public(parent)]

    found = []
    for base in list(bases):
        found += [b for b in public(base) if b not in found]
    bases[:] = found or [object]


class RepositoryFileLinks(SphinxPostTransform):
    """Markdown links to repository files outside the site become their text (see above)."""

    default_priority = 5  # before MyST's reference resolver (9)

    def run(self, **kwargs):
        from sphinx.addnodes import pending_xref

        for node in list(self.document.findall(pending_xref)):
            if node.get("reftype") != "myst":
                continue
            if node.get("refdomain") == "doc":
                if node["reftarget"] in self.env.all_docs:
                    continue
                base = DOCS / node["reftarget"]  # (an absolute docname stays absolute)
                path = next((base.with_name(base.name + s) for s in source_suffix
                             if base.with_name(base.name + s).exists()), base)
            else:
                source = Path(node.source or self.env.doc2path(self.env.docname)).parent
                path = source / node["reftarget"].split("#")[0]
            path = path.resolve()
            if path.exists() and path.is_relative_to(ROOT) and not path.is_relative_to(DOCS):
                text = node.astext() or str(path.relative_to(ROOT))
                node.replace_self(nodes.inline(text, text, classes=["repository-file"]))


def _skip_undocumented_routines(app, what, name, obj, skip, options):
    if skip or what not in ("class", "exception"):
        return None
    routine = inspect.isroutine(obj) or isinstance(obj, (property, classmethod, staticmethod))
    if routine and not getattr(obj, "__doc__", None):
        return True
    return None


def _napoleon_not_on_attributes(app):
    from sphinx.ext import napoleon

    for listener in list(app.events.listeners.get("autodoc-process-docstring", [])):
        if listener.handler is napoleon._process_docstring:
            app.disconnect(listener.id)

    def process(app, what, name, obj, options, lines):
        if what not in ("attribute", "data", "property"):
            napoleon._process_docstring(app, what, name, obj, options, lines)

    app.connect("autodoc-process-docstring", process)


def _module_comment(name, obj):
    """The ``#:`` comment of the module-level constant ``obj`` exported as ``name``, looked
    up in every loaded module of the package that holds the same object under that name."""
    import sys

    from sphinx.pycode import ModuleAnalyzer

    package, _, attr = name.rpartition(".")
    for modname, module in sorted(sys.modules.items()):
        if not (modname == package or modname.startswith(package + ".")) or getattr(module, attr, None) is not obj:
            continue
        try:
            docs = ModuleAnalyzer.for_module(modname).find_attr_docs()
        except Exception:  # a module without source
            continue
        if ("", attr) in docs:
            return list(docs[("", attr)])
    return None


def _constant_docs(app, what, name, obj, options, lines):
    if what not in ("data", "attribute"):
        return
    type_doc = inspect.getdoc(type(obj)) or ""
    if lines and "\n".join(lines).strip() == type_doc.strip():
        lines[:] = _module_comment(name, obj) or []


from sphinx.ext.autosummary import Autosummary, autosummary_toc  # noqa: E402


class TableOnlyAutosummary(Autosummary):
    """autosummary whose ``:toctree:`` generates the pages without listing them in the
    navigation (see above)."""

    def run(self):
        return [node for node in super().run() if not isinstance(node, autosummary_toc)]


class _Source(str):
    """A default value shown as the code that makes it."""

    def __repr__(self):
        return str(self)


def _dataclass_signature(app, what, name, obj, options, signature, return_annotation):
    """A dataclass's signature as Python that the signature parser reads: a field's
    ``default_factory`` is shown as its call (``dict()``, where the dataclass gives
    ``<factory>``, which sends the parser to a fallback that splits ``Dict[str, Any]`` at its
    comma), and the annotations evaluated (``from __future__ import annotations`` leaves them
    quoted strings)."""
    import dataclasses

    if what not in ("class", "exception") or not dataclasses.is_dataclass(obj) or not signature:
        return None
    from sphinx.util.inspect import signature as signature_of, stringify_signature

    try:
        sig = signature_of(obj.__init__, bound_method=True)
    except (TypeError, ValueError):
        return None
    factories = {f.name: f.default_factory for f in dataclasses.fields(obj)
                 if f.default_factory is not dataclasses.MISSING}
    params = [p.replace(default=_Source(f"{getattr(factories[p.name], '__qualname__', 'factory')}()"))
              if p.name in factories else p for p in sig.parameters.values()]
    sig = sig.replace(parameters=params)
    return stringify_signature(sig, show_return_annotation=False, unqualified_typehints=True), return_annotation


def setup(app):
    app.connect("autodoc-process-signature", _dataclass_signature)
    app.add_directive("autosummary", TableOnlyAutosummary, override=True)
    app.connect("autodoc-process-docstring", _constant_docs, priority=400)
    _napoleon_not_on_attributes(app)
    app.connect("autodoc-skip-member", _skip_undocumented_routines)
    app.connect("missing-reference", _resolve_alias)
    app.connect("autodoc-process-bases", _public_bases)
    app.add_post_transform(RepositoryFileLinks)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
