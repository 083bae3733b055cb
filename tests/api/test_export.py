"""ONNX export: the landmark graph's constant solve rows, and ONNX Runtime's landmarks against the torch path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from .conftest import face_picture


def test_vertex_rows_reproduce_the_solve():
    from cariface.geometry.deformation import DeformationModel
    from cariface.utils.testing import tiny_template

    dm = DeformationModel(tiny_template(15))
    g = torch.Generator().manual_seed(0)
    dr = dm.identity_dr(2, torch.float64) + 0.2 * torch.randn(2, dm.num_vertices, 9, generator=g, dtype=torch.float64)
    T = dm.dr_to_transform(dr)
    ids = np.array([0, 7, 100, dm.num_vertices - 1])
    W = torch.as_tensor(dm.vertex_rows(ids))
    sub = torch.einsum("kq,baq->bka", W, T.permute(0, 2, 1, 3).reshape(2, 3, -1))
    torch.testing.assert_close(sub, dm.solve(T)[:, ids], atol=1e-10, rtol=0)
    with pytest.raises(ValueError, match="vertex ids"):
        dm.vertex_rows([dm.num_vertices])


@pytest.mark.parametrize("head,arch", [(None, None), ("inner", None), ("all", None), ("all", "efficientnet_lite0")],
                         ids=["paper", "head_inner_and_flip", "head_all_and_flip", "effnet_head_all_and_flip"])
def test_onnx_landmarks_match_torch(tiny_ckpt, tmp_path, head, arch):
    pytest.importorskip("onnxruntime")
    from cariface import Predictor
    from cariface.export import OnnxLandmarks, export_onnx
    from cariface.inference.faces import crop_tensor
    from cariface.inference.images import as_rgb
    from tests.conftest import shared_dir

    if head:  # the heat-map head's points and the test-time flip go through the graph too
        from .conftest import IMAGE_SIZE, tiny_checkpoint

        more = {"encoder": {"arch": arch, "weights": None}} if arch else {}  # the transfer recipe's encoder
        tiny_ckpt = tiny_checkpoint(tmp_path / "head.ckpt", image_size=IMAGE_SIZE, steps=1,
                                    landmark_head={"enabled": True, "points": head, "width": 8}, eval_flip=True, **more)
    path = export_onnx(tiny_ckpt, tmp_path / "m.onnx")
    ort = OnnxLandmarks(path)
    pred = Predictor.from_checkpoint(tiny_ckpt)
    assert ort.spec == pred.spec
    images = [face_picture(seed=s) for s in range(3)]
    ref = sorted((shared_dir() / "reference/caricature_data_dev").glob("*.jpg"))[:4]
    images += [str(p) for p in ref]  # the real caricatures when ../shared is there
    x = torch.stack([crop_tensor(im, pred.find_face(im).crop, pred.image_size) for im in map(as_rgb, images)])
    torch_out = pred.model.infer(x, chunk=pred.network_batch)
    onnx_out = ort(x)
    assert onnx_out["landmarks"].shape == (len(images), 68, 2)
    np.testing.assert_array_equal(onnx_out["ids"], torch_out.landmark_ids.numpy())
    assert np.abs(onnx_out["landmarks"] - torch_out.landmarks.numpy()).max() < 1e-3  # crop px
    np.testing.assert_allclose(onnx_out["pose"], torch_out.pose.numpy(), atol=1e-4)
    one = ort(x[:1])  # one face: the graph's other branch of the decoder (its active rows only)
    np.testing.assert_array_equal(one["ids"], torch_out.landmark_ids[:1].numpy())
    assert np.abs(one["landmarks"] - torch_out.landmarks[:1].numpy()).max() < 1e-3
    # the decoder's folded matrix is stored once, though both branches of its batch If read it
    rows = pred.model.decoder._folded()[0].shape
    assert _tensor_shapes(path).count(list(rows)) == 1
    with pytest.raises(ValueError, match="crops"):
        ort(np.zeros((1, 3, 8, 8), np.float32))
    with pytest.raises(ValueError, match="dtype"):
        export_onnx(tiny_ckpt, tmp_path / "bad.onnx", dtype="float16")


def _tensor_shapes(path) -> list[list[int]]:
    """Shapes of every stored tensor of an ONNX file: initializers and Constant nodes, subgraphs included."""
    import onnx

    shapes = []

    def walk(graph):
        shapes.extend(list(t.dims) for t in graph.initializer)
        for node in graph.node:
            for a in node.attribute:
                if a.type == onnx.AttributeProto.TENSOR:
                    shapes.append(list(a.t.dims))
                elif a.type == onnx.AttributeProto.GRAPH:
                    walk(a.g)

    walk(onnx.load(str(path)).graph)
    return shapes


def test_padded_rows_by_hand():
    import scipy.sparse as sp

    from cariface.model.landmark_graph import _padded_rows

    m = sp.csr_matrix(np.array([[0.0, 2.0, 0.0, 3.0], [0.0, 0.0, 0.0, 0.0], [5.0, 0.0, 0.0, 0.0]]))
    cols, vals = _padded_rows(m)
    np.testing.assert_array_equal(cols, [[1, 3], [0, 0], [0, 0]])
    np.testing.assert_array_equal(vals, [[2.0, 3.0], [0.0, 0.0], [5.0, 0.0]])
    x = np.array([1.0, 10.0, 100.0, 1000.0])
    np.testing.assert_array_equal((x[cols] * vals).sum(1), m @ x)  # the padding adds nothing
