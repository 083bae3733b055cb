"""The block Cholesky solver against CHOLMOD, and the partition it rests on."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from cariface.geometry import DeformationModel, Template
from cariface.geometry.block_cholesky import BlockCholesky, bisect, vertex_separator
from cariface.geometry.solve import SparseCholesky, transform_solve
from tests.conftest import cap_mesh


@pytest.fixture(scope="module")
def system():
    v, f = cap_mesh(n=30)
    dm = DeformationModel(Template(v, f), backend="cholmod")
    return dm, dm._system, v


def test_bisect_gives_equal_parts_and_rejects_non_powers_of_two():
    pts = np.random.default_rng(0).normal(size=(1001, 3))
    part = bisect(pts, 8)
    sizes = np.bincount(part)
    assert len(sizes) == 8 and sizes.max() - sizes.min() <= 1
    with pytest.raises(ValueError, match="power of two"):
        bisect(pts, 6)


def test_separator_cuts_every_edge_between_patches(system):
    _, A, v = system
    part = bisect(v, 8)
    sep = vertex_separator(sp.csr_matrix(A), part)
    coo = sp.coo_matrix(A)
    inner = ~sep[coo.row] & ~sep[coo.col]
    assert not np.any(part[coo.row][inner] != part[coo.col][inner])
    assert 0 < sep.sum() < 0.3 * len(v)  # a thin cut, not most of the mesh


@pytest.mark.parametrize("patch_size", [40, 110, 10_000])  # 16 patches, 8, and one patch (no separator)
def test_block_solve_matches_cholmod(system, patch_size):
    _, A, v = system
    ref_solver = SparseCholesky(A)
    solver = BlockCholesky(A, v, patch_size=patch_size)
    assert solver.num_patches == 2 ** int(round(np.log2(max(1.0, len(v) / patch_size))))
    b = torch.randn(len(v), 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    ref = ref_solver.solve(b)
    x64 = solver.solve(b)
    assert torch.allclose(x64, ref, rtol=0, atol=1e-10 * ref.abs().max().item())
    assert torch.allclose(torch.as_tensor(A @ x64.numpy()), b, atol=1e-9)
    x32 = solver.solve(b.float())
    assert x32.dtype == torch.float32
    assert ((x32.double() - ref).norm() / ref.norm()).item() < 1e-5
    out = torch.full((len(v), 7), float("nan"), dtype=torch.float64)
    assert solver.solve(b, out=out) is out and torch.allclose(out, ref, atol=1e-10 * ref.abs().max().item())


def test_block_solver_rejects_wrong_point_count(system):
    _, A, v = system
    with pytest.raises(ValueError, match="rows"):
        BlockCholesky(A, v[:-1])


def test_transform_solve_gradcheck_through_block_solver():
    v, f = cap_mesh(n=10)
    dm = DeformationModel(Template(v, f), backend="cholmod")
    solver = BlockCholesky(dm._system, v, patch_size=25)
    assert solver.num_patches == 4 and solver.separator_size > 0
    N, Nt = dm._rhs_matrix(torch.device("cpu"), torch.float64)
    T = (torch.eye(3, dtype=torch.float64) + 0.1 * torch.randn(2, len(v), 3, 3, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda T: transform_solve(T, N, Nt, solver), (T,), eps=1e-6, atol=1e-6)


def test_all_backends_reconstruct_the_same_mesh(cap_template):
    torch.manual_seed(3)
    models = {b: DeformationModel(cap_template, backend=b) for b in ("sparse", "cholmod", "dense")}
    dr = models["sparse"].identity_dr(3, torch.float64) + 0.05 * torch.randn(3, cap_template.num_vertices, 9, dtype=torch.float64)
    out = {b: m.decode(dr) for b, m in models.items()}
    assert isinstance(models["sparse"].solver("cpu"), BlockCholesky)
    assert torch.allclose(out["sparse"], out["cholmod"], atol=1e-10)
    assert torch.allclose(out["sparse"], out["dense"], atol=1e-10)
    # float32 agrees with float64 to the float32 solve's accuracy on every backend
    for b, m in models.items():
        assert torch.allclose(m.decode(dr.float()).double(), out["cholmod"], atol=2e-5), b


def test_auto_backend_takes_cholmod_for_a_few_faces_and_blocks_for_many(cap_template):
    from cariface.geometry.deformation import AUTO_SMALL_BATCH
    from cariface.geometry.solve import SparseCholesky

    auto = DeformationModel(cap_template)
    few = AUTO_SMALL_BATCH["cpu"][1]
    assert auto.resolved_backend("cpu", 1) == auto.resolved_backend("cpu", few) == "cholmod"
    assert auto.resolved_backend("cpu", few + 1) == auto.resolved_backend("cpu") == "sparse"
    assert isinstance(auto.solver("cpu", 1), SparseCholesky) and isinstance(auto.solver("cpu", 32), BlockCholesky)
    assert DeformationModel(cap_template, backend="sparse").resolved_backend("cpu", 1) == "sparse"  # asked for
    torch.manual_seed(4)
    dr = auto.identity_dr(few + 1) + 0.05 * torch.randn(few + 1, cap_template.num_vertices, 9)
    wide = auto.decode(dr)  # the block solver
    # one face at a time through CHOLMOD: the same meshes to float32 round-off (each float32
    # backend is within 2e-5 of float64, above, so within 4e-5 of each other)
    for i in range(few):
        torch.testing.assert_close(auto.decode(dr[i : i + 1])[0], wide[i], atol=4e-5, rtol=0)


def test_full_precision_matmul_turns_tf32_off_for_cuda_only_and_restores_it():
    from cariface.geometry.solve import full_precision_matmul

    flags = torch.backends.cuda.matmul
    before = flags.allow_tf32
    try:
        flags.allow_tf32 = True
        with full_precision_matmul(torch.device("cuda")):  # setting the flag needs no GPU
            assert flags.allow_tf32 is False
        assert flags.allow_tf32 is True
        with full_precision_matmul(torch.device("cpu")):
            assert flags.allow_tf32 is True
    finally:
        flags.allow_tf32 = before


def test_two_component_mesh_round_trips_with_every_backend():
    # two caps side by side: one pinned vertex per component, patches straddle both
    v1, f1 = cap_mesh(n=12)
    v2 = v1 + np.array([1.5, 0.0, 0.0])
    v, f = np.concatenate([v1, v2]), np.concatenate([f1, f1 + len(v1)])
    tpl = Template(v - v.mean(0), f)
    target = torch.as_tensor(tpl.vertices) * torch.tensor([1.2, 0.9, 1.0], dtype=torch.float64)
    for backend in ("sparse", "cholmod", "dense"):
        dm = DeformationModel(tpl, backend=backend)
        out = dm.decode(dm.encode(target))[0]
        # each component is recovered up to its own translation
        for part in (slice(0, len(v1)), slice(len(v1), None)):
            a, b = out[part] - out[part].mean(0), target[part] - target[part].mean(0)
            assert torch.allclose(a, b, atol=1e-8), backend


def test_cholmod_solver_chunks_wide_right_hand_sides(system):
    _, A, v = system
    solver = SparseCholesky(A)
    b = torch.randn(len(v), 2 * solver.columns + 5, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    x = solver.solve(b)
    assert torch.allclose(torch.as_tensor(A @ x.numpy()), b, atol=1e-9)
    out = torch.empty_like(b)
    assert solver.solve(b, out=out) is out and torch.equal(out, x)
