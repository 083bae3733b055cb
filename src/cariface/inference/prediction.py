"""One image's prediction and the files it is saved as.

``Prediction.save(dir, name, image)`` writes, each file atomically:

* ``NAME.txt``: 68 lines ``x y``, original-image pixels (the Caricature-Data layout:
  it reads back with :func:`cariface.data.formats.read_landmarks` and can be scored
  or used as training labels);
* ``NAME.obj``: the mesh posed and placed in image coordinates
  (:attr:`Prediction.vertices_image`), so it overlays the picture in a mesh viewer;
* ``NAME_canonical.obj``: the mesh in the template frame (pose removed);
* ``NAME.json``: pose (scale, yaw / pitch / roll in degrees, translation), the face
  box and how it was found, the crop, which mesh was written (``mesh_source``: "network",
  the raw network mesh, unless a mesh consistency step replaced it), the checkpoint and the
  package version;
* ``NAME_overlay.jpg``: the image with the landmarks and the projected wireframe
  (only when the image is given).

The ``.json`` is written last, so its presence marks a finished image (a re-run
of ``cariface.predict`` skips those).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from cariface.data.crop import uncrop_landmarks
from cariface.data.formats import write_landmarks
from cariface.geometry.template import write_obj
from cariface.model.net_output import NetOutput
from cariface.utils.files import atomic_path, atomic_write_text

MESH_SOURCE_NETWORK = "network"
"""``Prediction.mesh_source`` of the raw network mesh (no mesh consistency step)."""

OUTPUT_SUFFIXES = (".txt", ".obj", "_canonical.obj", "_overlay.jpg", ".json")


def _rotation(rotvec) -> np.ndarray:
    """(3,) axis-angle -> (3, 3) float64 rotation matrix."""
    # roma (under geometry.rotation and geometry.camera) imports torch's compiler, as slow to load as
    # torch itself (docs/benchmarks.md): loaded here, when a prediction exists and a network (which
    # needs it anyway) has run, not when cariface.api is imported
    import roma

    return roma.rotvec_to_rotmat(torch.as_tensor(np.asarray(rotvec, dtype=np.float64))).numpy()


def posed_in_image(vertices: np.ndarray, pose: np.ndarray, crop: np.ndarray) -> np.ndarray:
    """Mesh vertices placed in original-image pixels.

    The weak-perspective camera (:func:`cariface.geometry.camera.project`) puts a
    vertex at crop pixel ``(t_x + s (Rv)_x, t_y - s (Rv)_y)``; the crop maps back
    with :func:`cariface.data.crop.uncrop_landmarks`. Depth gets the same scale and
    points away from the viewer, so (x right, y down, z into the picture) is a
    right-handed frame: a rotation of the camera frame, and triangle winding keeps
    its meaning.

    Args:
        vertices: (V, 3) template units, canonical frame.
        pose: (6,) ``[s, r_x, r_y, r_z, t_x, t_y]`` crop pixels.
        crop: (4,) ``[x0, y0, side, scale]``.
    Returns:
        (V, 3) float64, pixels of the original image (x, y) and pixels of depth (z).
    """
    v = np.asarray(vertices, dtype=np.float64)
    p = np.asarray(pose, dtype=np.float64).reshape(6)
    x0, y0, _, k = (float(c) for c in np.asarray(crop, dtype=np.float64).reshape(4))
    cam = v @ _rotation(p[1:4]).T
    u = p[4] + p[0] * cam[:, 0]
    w = p[5] - p[0] * cam[:, 1]
    return np.stack([x0 + (u + 0.5) / k, y0 + (w + 0.5) / k, -p[0] * cam[:, 2] / k], axis=1)


@dataclass(frozen=True)
class Prediction:
    """One face's result.

    landmarks: (68, 2) float64, original-image pixels (x right, y down).
    vertices: (V, 3) float64, template units, canonical frame (pose removed).
    pose: (6,) float64 ``[s, r_x, r_y, r_z, t_x, t_y]``, crop pixels.
    crop: (4,) float64 ``[x0, y0, side, scale]`` of the network's crop.
    landmarks_crop: (68, 2) float64, crop pixels.
    faces: (F, 3) int64 template triangles.
    landmark_ids: (68,) int64 mesh vertices behind the landmarks (contour ones chosen by the silhouette rule).
    vertices_image: (V, 3) float64 the posed mesh in original-image pixels (:func:`posed_in_image`);
        ``vertices_image[landmark_ids, :2] == landmarks`` for the paper's network without test-time
        flip; with a landmark head (its points replace projected ones) or the flip (the mean with
        the mirror's points) the landmarks are not projections of this mesh.
    box: (4,) float64 face box ``[x_min, y_min, x_max, y_max]`` the first crop came from, or None (whole image).
    box_source: "detector:NAME", "box" (given), "landmarks" (given), "whole_image" (no face found or no detector).
    image_shape: (H, W) of the original image.
    passes: network passes run (1 + refinements).
    info: extra plain-typed facts for the JSON (checkpoint, detector score, ...).
    mesh_source: which mesh ``vertices`` / ``pose`` are: "network" (the network's own) or the name of
        the mesh consistency step that replaced them (``Predictor(mesh_fit=...)``).
    """

    landmarks: np.ndarray
    vertices: np.ndarray
    pose: np.ndarray
    crop: np.ndarray
    landmarks_crop: np.ndarray
    faces: np.ndarray
    landmark_ids: np.ndarray | None = None
    vertices_image: np.ndarray | None = None
    box: np.ndarray | None = None
    box_source: str = "whole_image"
    image_shape: tuple = ()
    passes: int = 1
    info: dict = field(default_factory=dict)
    mesh_source: str = MESH_SOURCE_NETWORK

    @property
    def face_found(self) -> bool:
        """False when the first crop was the whole image (no face found, or no detector and no box)."""
        return self.box_source != "whole_image"

    def posed_vertices(self) -> np.ndarray:
        """(V, 3) vertices rotated into the camera frame (template units, y up)."""
        return self.vertices @ _rotation(self.pose[1:4]).T

    def save_mesh(self, path: str | Path, posed: bool = False) -> Path:
        """Write the mesh as .obj: canonical frame, or with ``posed=True`` in image pixels."""
        return write_obj(path, self.vertices_image if posed else self.vertices, self.faces)

    def pose_dict(self) -> dict:
        """Pose in readable units: scale (image px per template unit), yaw/pitch/roll degrees, translation px."""
        # geometry.camera is built on roma: loaded on first use, as in _rotation
        from cariface.geometry.camera import matrix_to_euler

        R = torch.as_tensor(_rotation(self.pose[1:4]))
        yaw, pitch, roll = (math.degrees(float(a)) for a in matrix_to_euler(R))
        x0, y0, _, k = (float(c) for c in self.crop)
        return {
            "scale_px_per_unit": float(self.pose[0]) / k,
            "yaw_deg": yaw, "pitch_deg": pitch, "roll_deg": roll,
            "translation_px": [x0 + (float(self.pose[4]) + 0.5) / k, y0 + (float(self.pose[5]) + 0.5) / k],
            "rotation_vector": [float(a) for a in self.pose[1:4]],
            "convention": "R = Rz(roll) Rx(pitch) Ry(yaw), template y up; translation = where the template "
                          "origin lands in the image",
        }

    def to_json(self) -> dict:
        """Plain-typed summary written as ``NAME.json`` (``info`` carries the checkpoint and package version)."""
        return {
            "image_shape": [int(s) for s in self.image_shape],
            "pose": self.pose_dict(),
            "face_box": None if self.box is None else [float(v) for v in self.box],
            "box_source": self.box_source,
            "face_found": bool(self.face_found),
            "crop": dict(zip(("x0", "y0", "side", "scale"), (float(c) for c in self.crop))),
            "passes": int(self.passes),
            "num_vertices": int(len(self.vertices)),
            "mesh_source": str(self.mesh_source),
            **self.info,
        }

    def save(self, folder: str | Path, name: str, image: np.ndarray | None = None) -> dict[str, Path]:
        """Write the files listed in the module docstring into ``folder``.

        Args:
            folder: output folder (created).
            name: file stem.
            image: (H, W, 3) uint8 RGB original image for the overlay (None: no overlay).
        Returns:
            {suffix: path} of the files written.
        """
        if self.vertices_image is None:
            raise ValueError("Prediction.save needs vertices_image (made by cariface.api.Predictor)")
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        files = {".txt": write_landmarks(out / f"{name}.txt", self.landmarks)}
        files[".obj"] = write_obj(out / f"{name}.obj", self.vertices_image, self.faces)
        files["_canonical.obj"] = write_obj(out / f"{name}_canonical.obj", self.vertices, self.faces)
        if image is not None:
            # the plotting module loads matplotlib (about a second): only when an overlay is drawn
            from cariface.eval.plots import draw_prediction

            pic = draw_prediction(image, self.landmarks, self.vertices_image[:, :2], self.faces)
            with atomic_path(out / f"{name}_overlay.jpg") as tmp:
                if not cv2.imwrite(str(tmp), cv2.cvtColor(pic, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90]):
                    raise ValueError(f"could not write {out / f'{name}_overlay.jpg'}")
            files["_overlay.jpg"] = out / f"{name}_overlay.jpg"
        files[".json"] = atomic_write_text(out / f"{name}.json", json.dumps(self.to_json(), indent=1))
        return files


def prediction_from(output: NetOutput, i: int, crop: np.ndarray, image_shape: tuple, faces: np.ndarray,
                    box: np.ndarray | None, box_source: str, passes: int, info: dict,
                    mesh_source: str = MESH_SOURCE_NETWORK) -> Prediction:
    """Face ``i`` of a network output (its mesh decoded), whose last crop was ``crop``, as a Prediction.

    Args:
        output: the :class:`~cariface.model.net_output.NetOutput` of the pictures' last passes.
        i: the face's row; crop: (4,) its last crop; image_shape: (H, W) of its picture.
        faces: (F, 3) the template's triangles; box, box_source: where its first crop came from.
        passes: network passes it had; info: plain facts for the JSON; mesh_source: see :class:`Prediction`.
    """
    lm_crop = output.landmarks[i].double().cpu().numpy()
    verts = output.vertices[i].double().cpu().numpy()
    pose = output.pose[i].double().cpu().numpy()
    crop = np.asarray(crop, dtype=np.float64)
    return Prediction(
        landmarks=uncrop_landmarks(lm_crop, crop), vertices=verts, pose=pose, crop=crop, landmarks_crop=lm_crop,
        faces=faces, landmark_ids=output.landmark_ids[i].cpu().numpy().astype(np.int64),
        vertices_image=posed_in_image(verts, pose, crop), box=box, box_source=box_source,
        image_shape=tuple(int(s) for s in image_shape[:2]), passes=int(passes), info=info, mesh_source=mesh_source,
    )
