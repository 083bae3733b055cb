"""Pure geometry on one fixed topology: template, DR, mesh solve, camera (torch in, torch out).

The names below load with their submodule on first use, so that ``cariface.geometry.landmarks``
(constants) or ``.template`` (the Template and its files) import without the deformation
model, whose rotation helpers pull roma and with it torch's compiler, a start-up cost as large
as torch's own (docs/benchmarks.md) that a prediction pays only once it loads a network.
"""

import importlib

_LAZY = {"DR_DIM": "deformation", "DeformationModel": "deformation", "matrix_to_sym": "deformation",
         "sym_to_matrix": "deformation", "Template": "template", "read_obj": "template",
         "read_template": "template", "write_obj": "template"}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["DR_DIM", "DeformationModel", "Template", "read_obj", "read_template", "write_obj", "matrix_to_sym", "sym_to_matrix"]
