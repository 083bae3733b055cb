"""The network through to the 2D landmarks as one plain graph, for ONNX export.

The full mesh needs the sparse solve (not an ONNX operator), but the landmarks
need only a few hundred of its rows: the 68 landmark vertices, the contour
candidates the silhouette rule chooses from, and the vertices of the triangles
around them (for the normals the rule looks at). Those rows of the linear map
T -> centred vertices are a constant dense matrix times the sparse right-hand
side (:meth:`cariface.geometry.deformation.DeformationModel.solve_rows`), so

    image -> encoder -> DR -> T (Rodrigues, per vertex) -> C (N vec T) -> sub-mesh -> contour rule -> project

is made of gathers, matrix products and element-wise operators only. The contour rule
is the network's label-free one (``eval_contour``, as in the Predictor), run on
the sub-mesh with re-numbered ids. With the network's landmark head its points
replace the projected ones (``CariFaceNet.with_head``), and with ``eval_flip``
the graph also runs the mirrored crop and averages, as :meth:`CariFaceNet.infer` does.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from cariface.geometry.camera import project
from cariface.geometry.deformation import transform_rows
from cariface.geometry.normals import face_normals
from cariface.model.network import CariFaceNet
from cariface.model.silhouette import gather_landmarks, update_landmark_ids


class LandmarkGraph(nn.Module):
    """image (B, 3, S, S) -> landmarks (B, 68, 2) crop px, pose (B, 6), landmark vertex ids (B, 68).

    Args:
        model: a :class:`~cariface.model.network.CariFaceNet` with the paper's DR decoder (its encoder,
            decoder and pose head are shared, not copied; the decoder's folded last layers are copied at
            construction, for a graph of the weights as they are).
        dtype: dtype of the constant rows and the product (float64 keeps the sub-mesh on the
            sparse solve's to round-off; docs/benchmarks.md compares the two).
    """

    def __init__(self, model: CariFaceNet, dtype: torch.dtype = torch.float64):
        super().__init__()
        if not isinstance(model, CariFaceNet):  # the 2D landmark regressor rows of Table 2 (DAN, VCNN)
            raise ValueError(f"{type(model).__name__} is not a mesh network: the ONNX landmark graph exports "
                             "CariFaceNet checkpoints only")
        self.encoder, self.decoder, self.pose_head = model.encoder, model.decoder, model.pose_head
        # the head is registered here (its weights are the graph's) and run through the network's encode
        self.head, self.encode, self.with_head = model.landmark_head, model.encode, model.with_head
        self.flip = bool(model.eval_flip)
        self.head_only = model.head_gives_every_point
        self.mirror = model.mirror_landmarks
        self.shape_dim = int(model.shape_dim)
        lm = model.landmark_ids.cpu().numpy()
        cand = model.contour_candidates.cpu().numpy()
        faces = model.faces.cpu().numpy()
        need = np.unique(np.concatenate([lm, cand.reshape(-1)]))
        around = faces[np.isin(faces, need).any(1)]  # triangles touching them: their normals
        # the vertices whose normals the rule reads first, then the rest of their triangles' corners
        sub = np.concatenate([need, np.setdiff1d(around.reshape(-1), need)])
        new = np.full(model.template.num_vertices, -1, dtype=np.int64)
        new[sub] = np.arange(len(sub))
        self.num_rows = int(len(sub))
        self.silhouette = bool(model.visibility_contour)  # the network's label-free rule (eval_contour)
        # sub-mesh = C b: C dense (U, V), a third of the bytes of the dense (U, 3V) rows of T -> sub-mesh;
        # b's neighbour sums go through the adjacency padded to one count K per vertex (zero weights
        # at vertex 0): K gathers of whole vertices (ONNX Runtime's Gather costs per index, and N's
        # own entries are a few per (vertex, component))
        q, d, A, free = model.deformation.rhs_parts()
        cols, weights = _padded_rows(A)
        fold, fold_bias = model.decoder._folded()
        self.register_buffer("decoder_rows", fold.detach().contiguous())  # (hidden, 9V): stored once (graph_forward)
        self.register_buffer("decoder_bias", fold_bias.detach().clone())
        self.register_buffer("solve_rows_t", torch.as_tensor(model.deformation.solve_rows(sub).T.copy(), dtype=dtype))
        self.register_buffer("q_rows", torch.as_tensor(q.T.copy(), dtype=dtype))  # (3, V)
        self.register_buffer("d_rows", torch.as_tensor(d.T.copy(), dtype=dtype))  # (3, V)
        self.register_buffer("half_free", torch.as_tensor(0.5 * free, dtype=dtype))  # (V,)
        self.register_buffer("adj_cols", torch.as_tensor(cols))  # (V, K)
        self.register_buffer("adj_weights", torch.as_tensor(weights, dtype=dtype))  # (V, K)
        self.register_buffer("sub_landmarks", torch.as_tensor(new[lm]))
        self.register_buffer("sub_candidates", torch.as_tensor(new[cand]))
        self.register_buffer("sub_faces", torch.as_tensor(new[around]))
        self.register_buffer("sub_to_full", torch.as_tensor(sub, dtype=torch.int64))
        # vertex normal = sum of incident face normals, for the rule's vertices only (the first rows
        # of the sub-mesh): a constant incidence matrix (index_add with repeated indices has no ONNX form)
        inc = np.zeros((len(need), len(around)), dtype=np.float32)
        for k in range(3):
            rows = new[around[:, k]]
            np.add.at(inc, (rows[rows < len(need)], np.nonzero(rows < len(need))[0]), 1.0)
        self.register_buffer("incidence", torch.as_tensor(inc))
        self.dtype_ = dtype

    def forward(self, image: torch.Tensor):
        if not self.flip:
            return self._landmarks(*self.encode(image))
        # the network's test-time flip (eval_flip), as CariFaceNet.infer runs it: the crop and
        # its mirror in one batch, the mirror's mesh left out when the head gives every point
        B = image.shape[0]
        out, head_lm = self.encode(torch.cat([image, torch.flip(image, dims=[-1])]))
        if self.head_only:
            lm, pose, ids = self._landmarks(out[:B], head_lm[:B])
            mirrored = head_lm[B:].to(lm.dtype)
        else:
            lm, pose, ids = self._landmarks(out, head_lm)
            lm, mirrored, pose, ids = lm[:B], lm[B:], pose[:B], ids[:B]
        return 0.5 * (lm + self.mirror(mirrored, image.shape[-1])), pose, ids

    def _landmarks(self, out: torch.Tensor, head_lm: torch.Tensor | None):
        """Encoder code (B, shape_dim + 6) [and head landmarks] -> (landmarks, pose, ids) of forward."""
        code, raw_pose = out[:, : self.shape_dim], out[:, self.shape_dim :]
        dr = self.decoder.graph_forward(code, self.decoder_rows, self.decoder_bias).float()
        pose = self.pose_head(raw_pose.float())
        B, V = dr.shape[:2]
        Tt = transform_rows(dr).to(self.dtype_)  # [c, a, b, j] = T[b, j, a, c]
        q = self.q_rows[:, None, None, :]
        # per vertex j its 12 numbers (T_j, T_j q_j), vertex-major for the gathers; their weighted
        # neighbour sums, one padded slot of the adjacency at a time
        ring = torch.cat([Tt.reshape(9, B, V), (Tt * q).sum(0)]).permute(2, 1, 0)  # (V, B, 12)
        total = ring[self.adj_cols[:, 0]] * self.adj_weights[:, 0, None, None]
        for k in range(1, self.adj_cols.shape[1]):
            total = total + ring[self.adj_cols[:, k]] * self.adj_weights[:, k, None, None]
        total = total.permute(2, 1, 0)  # (12, B, V)
        # b_i = 1/2 f_i (T_i d_i + (sum_j c_ij T_j) q_i - sum_j c_ij T_j q_j), rows a (rhs_parts)
        rhs = self.half_free * ((Tt * self.d_rows[:, None, None, :]).sum(0) + (total[:9].reshape(3, 3, B, V) * q).sum(0)
                                - total[9:])  # (3, B, V)
        sub = (rhs.reshape(3 * B, V) @ self.solve_rows_t).reshape(3, B, -1).permute(1, 2, 0).float()  # (B, U, 3)
        # the rule's face centre is the projected mesh mean, 0 for the centred mesh:
        # a last point of minus the sub-mesh's sum makes the sub-mesh's mean 0 too
        sub = torch.cat([sub, -sub.sum(1, keepdim=True)], 1)
        if self.silhouette:
            n = self.incidence @ face_normals(sub, self.sub_faces, unit=False)  # vertex_normals without a scatter
            n = n / n.norm(dim=-1, keepdim=True).clamp_min(torch.finfo(n.dtype).tiny)
            n = torch.cat([n, n.new_zeros((B, sub.shape[1] - n.shape[1], 3))], 1)  # rows the rule does not read
            ids = update_landmark_ids(sub, pose, self.sub_landmarks, self.sub_candidates, None, "visibility",
                                      normals=n)
        else:
            ids = self.sub_landmarks.expand(B, 68)
        return self.with_head(project(gather_landmarks(sub, ids), pose), head_lm), pose, self.sub_to_full[ids]


def _padded_rows(N) -> tuple[np.ndarray, np.ndarray]:
    """A scipy sparse (n, m) matrix -> its entries row by row, padded to the longest row: columns
    (n, K) int64 and values (n, K) float64, with zeros at column 0 in the padding."""
    N = N.tocsr()
    counts = np.diff(N.indptr)
    K = max(1, int(counts.max(initial=0)))
    cols = np.zeros((N.shape[0], K), dtype=np.int64)
    vals = np.zeros((N.shape[0], K), dtype=np.float64)
    slot = np.arange(N.nnz) - np.repeat(N.indptr[:-1], counts)  # each entry's place within its row
    rows = np.repeat(np.arange(N.shape[0]), counts)
    cols[rows, slot], vals[rows, slot] = N.indices, N.data
    return cols, vals
