"""Pure geometry on one fixed topology: template, DR, mesh solve, camera (torch in, torch out)."""

from .deformation import DR_DIM, DeformationModel, matrix_to_sym, sym_to_matrix
from .template import Template

try:  # the readers land with the template module
    from .template import load_template, read_obj, write_obj  # noqa: F401
except ImportError:  # pragma: no cover
    pass

__all__ = ["DR_DIM", "DeformationModel", "Template", "load_template", "read_obj", "write_obj", "matrix_to_sym", "sym_to_matrix"]
