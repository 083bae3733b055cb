"""Silhouette update of the 17 contour landmarks (iBUG 0..16).

Under a turned head the visible jaw line is not a fixed set of vertices. Each
contour landmark j therefore has K candidate vertices (``template.contour_candidates``
row j, back of the face -> front); at every step the landmark vertex of j is
re-chosen among them. Two criteria:

* ``label`` (training only - the paper's update; validation and test must not
  see the labels, see ``CariFaceNet.infer``): the candidate
  whose projection is closest to the labelled 2D landmark j.
* ``visibility`` (validation, test and inference, no labels): the rule the
  synthetic labels follow (:mod:`cariface.synth.labels`). A contour landmark
  whose fixed vertex faces the camera (camera-frame normal z above 0.05) keeps
  it; otherwise it takes the candidate where the row turns from facing away to
  facing the camera, i.e. the occluding contour (the crossing that projects
  furthest from the face centre when there are several).
* ``outline`` (no labels): the candidate that lies furthest out from the
  projected face centre along its row's direction.

The choice is an index; no gradient flows through it.
"""

from __future__ import annotations

import torch

from cariface.geometry.camera import camera_depth, pose_rotation, project
from cariface.geometry.landmarks import CONTOUR, NUM_CONTOUR, NUM_LANDMARKS
from cariface.geometry.normals import vertex_normals

FACING_THRESHOLD = 0.05  # camera-frame normal z above which a contour vertex counts as facing the camera


def _visibility_choice(vertices, pose, landmark_ids, candidates, faces, pix, normals=None, centre=None) -> torch.Tensor:
    """(B, 17) chosen candidate positions or -1 where the fixed vertex is kept."""
    if normals is None:
        if faces is None:
            raise ValueError("visibility mode needs the template faces (F, 3)")
        normals = vertex_normals(vertices, faces.to(vertices.device))
    nz = camera_depth(normals, pose)  # (B, V) camera z of normals
    nz_c = nz[:, candidates.reshape(-1)].reshape(-1, NUM_CONTOUR, candidates.shape[1])
    if centre is None:
        centre = project(vertices.mean(1, keepdim=True), pose)  # (B, 1, 2)
    return _choose_visible(nz_c, nz[:, landmark_ids[CONTOUR].to(vertices.device)], pix, centre)


def _choose_visible(nz_c: torch.Tensor, nz_fixed: torch.Tensor, pix: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """The visibility rule on what it reads: camera z of the candidates' unit normals (B, 17, K), of the
    fixed contour vertices' (B, 17), the candidates' pixels (B, 17, K, 2), the projected centre (B, 1, 2)
    -> (B, 17) chosen candidate positions or -1 where the fixed vertex is kept."""
    K = nz_c.shape[-1]
    cross = (nz_c[..., :-1] <= 0) & (nz_c[..., 1:] > 0)  # (B, 17, K-1)
    out = (pix[..., :-1, :] - centre[:, :, None, :]).norm(dim=-1)
    k = torch.where(cross, out, torch.full_like(out, -float("inf"))).argmax(-1)  # (B, 17)
    a = torch.gather(nz_c, 2, k[..., None])[..., 0].abs()
    b = torch.gather(nz_c, 2, (k + 1)[..., None])[..., 0].abs()
    pick = torch.where(b < a, k + 1, k)
    # no crossing: the whole row faces the camera (take its back end) or faces away (its front end)
    fallback = torch.where(nz_c[..., 0] > 0, torch.zeros_like(k), torch.full_like(k, K - 1))
    pick = torch.where(cross.any(-1), pick, fallback)
    return torch.where(nz_fixed > FACING_THRESHOLD, torch.full_like(pick, -1), pick)


def _candidate_pixels(vertices: torch.Tensor, pose: torch.Tensor, candidates: torch.Tensor,
                      rotation: torch.Tensor | None = None) -> torch.Tensor:
    B = vertices.shape[0]
    J, K = candidates.shape
    pts = vertices.index_select(1, candidates.reshape(-1))  # (B, J*K, 3)
    return project(pts, pose, rotation).reshape(B, J, K, 2)


@torch.no_grad()
def update_landmark_ids(
    vertices: torch.Tensor,
    pose: torch.Tensor,
    landmark_ids: torch.Tensor,
    candidates: torch.Tensor,
    target: torch.Tensor | None = None,
    mode: str = "label",
    faces: torch.Tensor | None = None,
    normals: torch.Tensor | None = None,
    centre: torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-sample landmark vertex ids with the contour ids re-chosen.

    Args:
        vertices: (B, V, 3) predicted vertices, template units.
        pose: (B, 6) predicted pose.
        landmark_ids: (68,) int64 fixed landmark vertex ids.
        candidates: (17, K) int64 candidate vertex ids per contour landmark.
        target: (B, 68, 2) labelled landmarks in crop pixels (needed for ``label``).
        mode: "label", "visibility" or "outline" (see module docstring).
        faces: (F, 3) int64 template triangles (needed for ``visibility`` unless ``normals`` is given).
        normals: optional (B, V, 3) unit vertex normals (template frame) for ``visibility``,
            e.g. from a graph without scatter operators; None: from ``faces``.
        centre: optional (B, 1, 2) projected face centre for ``visibility`` (None: the projected
            mean of ``vertices``); lets ``vertices`` be a sub-mesh of the face (see
            :class:`VisibilityRule`).
    Returns:
        (B, 68) int64 vertex ids; rows 17..67 equal ``landmark_ids``.
    """
    if candidates.dim() != 2 or candidates.shape[0] != NUM_CONTOUR:
        raise ValueError(f"contour candidates must be (17, K), got {tuple(candidates.shape)}")
    if landmark_ids.shape != (NUM_LANDMARKS,):
        raise ValueError(f"landmark_ids must be (68,), got {tuple(landmark_ids.shape)}")
    B = vertices.shape[0]
    pix = _candidate_pixels(vertices, pose, candidates)  # (B,17,K,2)
    if mode == "label":
        if target is None or target.shape != (B, NUM_LANDMARKS, 2):
            raise ValueError(f"label mode needs target (B,68,2) landmarks, got {None if target is None else tuple(target.shape)}")
        d = (pix - target[:, CONTOUR, None, :].to(pix.dtype)).square().sum(-1)  # (B,17,K)
        best = d.argmin(-1)
    elif mode == "outline":
        centre = project(vertices.mean(1, keepdim=True), pose)  # (B,1,2)
        rel = pix - centre[:, :, None, :]
        direction = rel.mean(2, keepdim=True)
        direction = direction / direction.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        best = (rel * direction).sum(-1).argmax(-1)
    elif mode == "visibility":
        best = _visibility_choice(vertices, pose, landmark_ids, candidates, faces, pix, normals, centre)
    else:
        raise ValueError(f"silhouette mode must be 'label', 'visibility' or 'outline', got {mode!r}")
    return _assign(landmark_ids.to(vertices.device), candidates.to(vertices.device), best)


def _assign(landmark_ids: torch.Tensor, candidates: torch.Tensor, best: torch.Tensor) -> torch.Tensor:
    """(68,) fixed ids, (17, K) candidates, (B, 17) chosen positions (-1: keep) -> (B, 68) ids."""
    ids = landmark_ids.expand(best.shape[0], NUM_LANDMARKS).clone()
    chosen = torch.gather(candidates.expand(best.shape[0], -1, -1), 2, best.clamp_min(0)[..., None])[..., 0]
    ids[:, CONTOUR] = torch.where(best >= 0, chosen, ids[:, CONTOUR])
    return ids


# component orders of a cross product (index_select: a fifth of the cost of indexing with a list)
_YZX, _ZXY = torch.tensor([1, 2, 0]), torch.tensor([2, 0, 1])


class VisibilityRule:
    """The label-free ``visibility`` update on the few vertices it looks at.

    The rule reads the normals of the 17 fixed contour vertices and of the contour
    candidates, the candidates' projections and the projected mesh centre. A vertex
    normal needs only the triangles around its vertex, so the rule computes the
    normals of those vertices alone (a couple of hundred of the mesh's thousands),
    from the triangles around them, and rotates the pose once for all its
    projections: the same ids as ``update_landmark_ids(vertices, pose, landmark_ids,
    candidates, mode="visibility", faces=faces)`` at a fraction of its cost (each
    normal sums the same triangles in the same order, so the comparisons see the
    same numbers).

    Args:
        landmark_ids: (68,) int64 fixed landmark vertex ids.
        candidates: (17, K) int64 contour candidate ids.
        faces: (F, 3) int64 template triangles.
    """

    def __init__(self, landmark_ids: torch.Tensor, candidates: torch.Tensor, faces: torch.Tensor):
        lm, cand, f = (torch.as_tensor(t).detach().cpu().long() for t in (landmark_ids, candidates, faces))
        need = torch.unique(torch.cat([lm[CONTOUR], cand.reshape(-1)]))
        around = f[torch.isin(f, need).any(1)]  # every triangle touching a needed vertex, in mesh order
        slot = torch.full((int(f.max().clamp_min(need.max())) + 1,), len(need), dtype=torch.long)
        slot[need] = torch.arange(len(need))  # full id -> row of the needed normals; others -> a spare row
        self.need, self.around = need, around
        self._slots_by_corner = slot[around].t().reshape(-1)  # needed-normal rows: all corners 0, then 1, then 2
        self.fixed, self.candidates = slot[lm[CONTOUR]], slot[cand]
        self.landmark_ids, self.full_candidates = lm, cand
        self._on: dict = {}

    def _tensors(self, device: torch.device) -> tuple:
        key = str(device)
        if key not in self._on:  # constants moved once per device, not per call
            self._on[key] = tuple(t.to(device) for t in (self.around.reshape(-1), self._slots_by_corner, self.fixed,
                                                         self.candidates, self.landmark_ids, self.full_candidates,
                                                         _YZX, _ZXY))
        return self._on[key]

    @torch.no_grad()
    def __call__(self, vertices: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """vertices (B, V, 3) full meshes, pose (B, 6) -> (B, 68) int64 landmark vertex ids of the full mesh."""
        corner_ids, slots, fixed, cand, lm, full_cand, yzx, zxy = self._tensors(vertices.device)
        B = vertices.shape[0]
        R = pose_rotation(pose)
        # (F, corner, B, xyz): the face axis first, so the normals gather by index_add_ along
        # dimension 0 (along dimension 1 it took four times as long)
        corners = vertices.index_select(1, corner_ids).view(B, -1, 3, 3).permute(1, 2, 0, 3)
        edge = corners[:, 1:] - corners[:, :1]  # (b - a, c - a)
        e1, e2 = edge[:, 0], edge[:, 1]
        # area-weighted triangle normals (b - a) x (c - a), as vertex_normals sums them; written out
        # because torch.cross took a tenth of the rule's time on these thousand rows
        fn = e1.index_select(-1, yzx) * e2.index_select(-1, zxy) - e1.index_select(-1, zxy) * e2.index_select(-1, yzx)
        n = vertices.new_zeros(len(self.need) + 1, B, 3)
        F = fn.shape[0]
        for k in range(3):  # corner by corner, in triangle order: vertex_normals' order of additions
            n.index_add_(0, slots[k * F : (k + 1) * F], fn)
        n = n[:-1].transpose(0, 1)  # (B, needed, 3)
        n = n / n.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(n.dtype).tiny)  # vertex_normals' guard
        nz = camera_depth(n, pose, R)  # (B, needed) camera z of the unit normals
        pix = _candidate_pixels(vertices, pose, full_cand, R)
        centre = project(vertices.mean(1, keepdim=True), pose, R)
        best = _choose_visible(nz.index_select(1, cand.reshape(-1)).view(B, *cand.shape), nz.index_select(1, fixed),
                               pix, centre)
        return _assign(lm, full_cand, best)


def gather_landmarks(vertices: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
    """Landmark vertices: vertices (B, V, 3), ids (68,) or (B, 68) -> (B, 68, 3) (differentiable)."""
    if ids.dim() == 1:
        return vertices[:, ids]
    return torch.gather(vertices, 1, ids[..., None].expand(-1, -1, 3))
