"""Weak-perspective camera: pose parameters, rotations and projection.

Pose vector layout, shape (..., 6), float:

    [s, r_x, r_y, r_z, t_x, t_y]

* ``s``   scale, crop pixels per template unit (> 0).
* ``r``   axis-angle rotation vector (radians) taking the template frame to the
          camera frame. Axis-angle is used rather than Euler angles because it
          has no gimbal lock and is what the network regresses; use
          :func:`euler_to_matrix` / :func:`matrix_to_euler` for yaw/pitch/roll.
* ``t``   crop-pixel position (x right, y down) where the template origin lands.

Frames. The template is y up, +z towards the viewer, x to the subject's left
as seen by the viewer (image right). The image is x right, y down, origin at
the top-left corner of the crop. **The y flip happens here and only here**, in
:func:`project` (torch, batched) and its numpy twin :func:`project_points`:

    u = t_x + s * (R v)_x
    v = t_y - s * (R v)_y

Euler convention (radians): ``R = R_z(roll) @ R_x(pitch) @ R_y(yaw)``; see
:func:`euler_to_matrix` for the signs.
"""

from __future__ import annotations

import math

import numpy as np
import roma
import torch

from .rotation import exp_so3

POSE_DIM = 6


def _check_last(x: torch.Tensor, n: int, name: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.shape[-1] != n:
        raise ValueError(f"{name} must have last dimension {n}, got shape {tuple(x.shape)}")


def pose_rotation(pose: torch.Tensor) -> torch.Tensor:
    """Rotation matrices of pose vectors.

    Args:
        pose: (..., 6) pose vectors (layout in the module docstring).
    Returns:
        (..., 3, 3) rotation matrices, template frame -> camera frame.
    """
    _check_last(pose, POSE_DIM, "pose")
    return exp_so3(pose[..., 1:4])


def make_pose(scale, rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """Assemble pose vectors.

    Args:
        scale: (...,) or float, pixels per template unit.
        rotation: (..., 3) axis-angle or (..., 3, 3) rotation matrices (told apart by
            having one more dimension than ``translation``).
        translation: (..., 2) crop pixels.
    Returns:
        (..., 6) pose vectors.
    """
    if rotation.dim() == translation.dim() + 1:  # matrices; (B,3) alone would be ambiguous at B = 3
        rotation = roma.rotmat_to_rotvec(rotation)
    _check_last(rotation, 3, "rotation")
    _check_last(translation, 2, "translation")
    scale = torch.as_tensor(scale, dtype=rotation.dtype, device=rotation.device)
    scale = scale.expand(rotation.shape[:-1])
    return torch.cat([scale[..., None], rotation, translation], dim=-1)


def project(points: torch.Tensor, pose: torch.Tensor, rotation: torch.Tensor | None = None) -> torch.Tensor:
    """Weak-perspective projection into crop pixels.

    Args:
        points: (B, N, 3) template-frame points, template units.
        pose: (B, 6) pose vectors.
        rotation: optional (B, 3, 3) ``pose_rotation(pose)``, for callers that project
            several point sets under one pose (the rotation is most of a small projection's cost).
    Returns:
        (B, N, 2) pixel coordinates (x right, y down).
    """
    _check_last(points, 3, "points")
    _check_last(pose, POSE_DIM, "pose")
    if points.dim() != 3 or pose.dim() != 2 or points.shape[0] != pose.shape[0]:
        raise ValueError(
            f"project expects points (B,N,3) and pose (B,6); got {tuple(points.shape)} and {tuple(pose.shape)}"
        )
    R = pose_rotation(pose) if rotation is None else rotation
    cam = torch.bmm(points, R.transpose(1, 2))  # (R p)^T = p^T R^T; einsum took three times as long at B = 1
    s = pose[:, 0, None]
    u = pose[:, None, 4] + s * cam[..., 0]
    v = pose[:, None, 5] - s * cam[..., 1]  # the one y flip: template y up -> image y down
    return torch.stack([u, v], dim=-1)


def project_points(points: np.ndarray, pose: np.ndarray, rotation: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`project` for one pose in numpy (the synthetic world's hot path), with the same y flip.

    Args:
        points: (N, 3) template-frame points, template units.
        pose: (6,) pose vector ``[s, r_x, r_y, r_z, t_x, t_y]``.
        rotation: (3, 3) the pose's rotation if already known (saves recomputing it).
    Returns:
        pixels (N, 2) crop pixels, depth (N,) camera-frame z (towards the viewer),
        rotation (3, 3) template -> camera.
    """
    R = rotation if rotation is not None else pose_rotation(torch.as_tensor(pose, dtype=torch.float64)).numpy()
    cam = points @ R.T
    s, tx, ty = pose[0], pose[4], pose[5]
    pix = np.stack([tx + s * cam[:, 0], ty - s * cam[:, 1]], axis=1)  # the same y flip as project
    return pix, cam[:, 2], R


def initial_pose(landmarks_3d: np.ndarray, image_size: int, box_fill: float = 1 / 1.2) -> tuple[float, float, float]:
    """Scale and translation that frame the template's landmarks in a square crop.

    Args:
        landmarks_3d: (68, 3) template landmark positions, template units (y up).
        image_size: crop side W in pixels.
        box_fill: fraction of the crop side taken by the larger side of the
            landmark box.
    Returns:
        (s0, tx0, ty0): pixels per template unit and the crop pixel of the template origin.
    """
    lm = np.asarray(landmarks_3d, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[1] != 3 or not np.isfinite(lm).all():
        raise ValueError(f"landmarks_3d must be a finite (N,3) array, got shape {lm.shape}")
    lo, hi = lm[:, :2].min(0), lm[:, :2].max(0)
    side = float(max(hi - lo))
    if side <= 0:
        raise ValueError("template landmarks span no area; cannot derive an initial scale")
    s0 = box_fill * image_size / side
    cx, cy = (lo + hi) / 2
    centre = (image_size - 1) / 2.0  # pixel centres at integers: the crop spans [-0.5, W-0.5]
    return s0, centre - s0 * cx, centre + s0 * cy  # + because image y points down


def unproject(pixels: torch.Tensor, depth: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`project` given each point's camera-frame depth.

    Args:
        pixels: (B, N, 2) crop pixels.
        depth: (B, N) camera-frame z of each point, template units.
        pose: (B, 6) pose vectors.
    Returns:
        (B, N, 3) template-frame points.
    """
    _check_last(pixels, 2, "pixels")
    R = pose_rotation(pose)
    s = pose[:, 0, None]
    x = (pixels[..., 0] - pose[:, None, 4]) / s
    y = -(pixels[..., 1] - pose[:, None, 5]) / s
    cam = torch.stack([x, y, depth], dim=-1)
    return torch.einsum("bji,bnj->bni", R, cam)


def camera_depth(points: torch.Tensor, pose: torch.Tensor, rotation: torch.Tensor | None = None) -> torch.Tensor:
    """Camera-frame z (towards the viewer) of template points: (B,N,3),(B,6) -> (B,N);
    ``rotation``: optional (B,3,3) ``pose_rotation(pose)``, as in :func:`project`."""
    R = pose_rotation(pose) if rotation is None else rotation
    return torch.bmm(points, R[:, 2, :, None])[..., 0]


def _axis(angle: torch.Tensor, axis: int) -> torch.Tensor:
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(angle), torch.zeros_like(angle)
    if axis == 0:
        rows = [o, z, z, z, c, -s, z, s, c]
    elif axis == 1:
        rows = [c, z, s, z, o, z, -s, z, c]
    else:
        rows = [c, -s, z, s, c, z, z, z, o]
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def euler_to_matrix(yaw: torch.Tensor, pitch: torch.Tensor, roll: torch.Tensor) -> torch.Tensor:
    """Rotation from yaw, pitch and roll in radians: ``R = R_z(roll) R_x(pitch) R_y(yaw)``.

    Signs (template y up, +z to viewer): positive yaw turns the nose towards
    +x (image right); positive pitch turns the nose towards -y in the template
    frame, i.e. the face looks down in the image; positive roll rotates
    counter-clockwise in the template frame, i.e. clockwise in the image.

    Args:
        yaw, pitch, roll: (...,) radians.
    Returns:
        (..., 3, 3) rotation matrices.
    """
    yaw, pitch, roll = torch.broadcast_tensors(*(torch.as_tensor(a) for a in (yaw, pitch, roll)))
    return _axis(roll, 2) @ _axis(pitch, 0) @ _axis(yaw, 1)


def matrix_to_euler(R: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inverse of :func:`euler_to_matrix` for |pitch| < 90 degrees.

    Args:
        R: (..., 3, 3) rotation matrices.
    Returns:
        yaw, pitch, roll: each (...,) radians.
    """
    # Rz leaves the third row alone: R[2] = (-cos p sin y, sin p, cos p cos y); column 1 gives roll.
    pitch = torch.asin(torch.clamp(R[..., 2, 1], -1.0, 1.0))
    yaw = torch.atan2(-R[..., 2, 0], R[..., 2, 2])
    roll = torch.atan2(-R[..., 0, 1], R[..., 1, 1])
    return yaw, pitch, roll


def degrees(x: float) -> float:
    """Degrees to radians, for readable configs."""
    return x * math.pi / 180.0
