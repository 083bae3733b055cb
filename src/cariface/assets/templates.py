"""Template resolution: the one function that turns a template spec into a ``Template``.

    load_template(spec) -> Template
        spec: a Template (returned as is), "bfm" (the built-in face model's template),
              a CaricatureFace folder or a mean_face.obj path (read by
              cariface.geometry.template.read_template), or a checkpoint's template
              entry (dict of tensors, cariface.geometry.template.template_from_tensors).

It lives here, above geometry, because "bfm" needs the face-model asset and
cariface.geometry imports nothing from the rest of the package. Every place that
accepts a template spec (model, data module, train, stats CLI) calls it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

from cariface.geometry.template import Template, read_template, template_from_tensors

from .face_model import load_face_model

BUILTIN = "bfm"


def load_template(spec: Template | str | os.PathLike | Mapping = BUILTIN) -> Template:
    """Resolve a template spec (see the module docstring) to a Template.

    Raises:
        FileNotFoundError: a path that does not exist or a folder without mean_face.obj.
        ValueError: an empty or unsupported spec, or a malformed mesh / id file (named).
    """
    if isinstance(spec, Template):
        return spec
    if isinstance(spec, Mapping):
        return template_from_tensors(spec)
    if isinstance(spec, str) and spec == BUILTIN:
        return load_face_model().template
    if not isinstance(spec, (str, os.PathLike)) or not str(spec):
        raise ValueError(f"template spec must be a Template, 'bfm', a folder or .obj path, or a checkpoint "
                         f"template entry; got {spec!r}")
    return read_template(spec)
