"""The network passes of a batch of pictures: first crop, refinements, each picture's last mesh.

Only each picture's last pass needs a mesh. A pass does not know it is the last until the
next crop has been compared with its own (``tol``), so the passes keep their codes and the
meshes of the last ones are decoded at the end (for a network whose landmarks need the mesh,
every pass has one anyway). Then the mesh consistency step, when there is one, sees each
picture's last crop and that pass's output (:func:`run_passes`'s ``mesh_fit``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
import torch

from cariface.inference.faces import crop_tensor
from cariface.inference.refinement import refine
from cariface.model.net_output import NetOutput

MeshFit = Callable[[torch.nn.Module, torch.Tensor, NetOutput], NetOutput]
"""``mesh_fit(network, crops (B,3,S,S), output) -> output``: the mesh consistency step's signature."""


class Passes(NamedTuple):
    """What :func:`run_passes` gives for N pictures.

    crops: N (4,) each picture's last crop. output: the NetOutput of each picture's last pass (N rows),
    mesh included. used: N ints, the passes each picture had. inputs: (N, 3, S, S) what each picture's
    last pass saw (on the network's device), for the mesh consistency step; None without one.
    """

    crops: list[np.ndarray]
    output: NetOutput
    used: list[int]
    inputs: torch.Tensor | None


def run_passes(network, images: Sequence[np.ndarray], crops: Sequence[np.ndarray], passes: Sequence[int],
               image_size: int, crop_scale: float, border: str = "replicate", context: float | None = None,
               tol: float | None = None, chunk: int | str | None = "auto", device: str | torch.device = "cpu",
               mesh_fit: MeshFit | None = None) -> Passes:
    """First pass and refinement passes for many pictures at once (module docstring).

    Args:
        network: a :class:`~cariface.model.network.CariFaceNet` in eval mode on ``device``.
        images: N (H, W, 3) uint8 RGB pictures; crops: N (4,) their first crops.
        passes: N ints, the passes each may have (1 + its refinements).
        image_size, crop_scale, border, context, tol: the refinement's
            (:func:`cariface.inference.refinement.refine`).
        chunk: faces per forward pass (:meth:`CariFaceNet.infer`).
        device: where the network runs.
        mesh_fit: None (the raw network mesh) or ``mesh_fit(network, crops, output) -> output``
            called once on every picture's last pass: its crops (N, 3, S, S) and output (mesh
            included); what it returns is written.
    Returns:
        :class:`Passes`.
    """
    crops = [np.asarray(c, dtype=np.float64) for c in crops]
    inputs = [crop_tensor(im, c, image_size, border) for im, c in zip(images, crops)]

    def run(x: torch.Tensor) -> NetOutput:
        return network.infer(x.to(device), chunk=chunk, mesh=False)

    first = run(torch.stack(inputs))
    crops, out, used = refine(images, crops, first, passes, run, image_size, crop_scale, border, context, tol,
                              inputs=inputs)
    out = network.infer(out, chunk=chunk)  # the mesh of each picture's last pass, where it was left out
    if mesh_fit is None:
        return Passes(crops, out, used, None)
    x = torch.stack(inputs).to(device)
    return Passes(crops, mesh_fit(network, x, out), used, x)
