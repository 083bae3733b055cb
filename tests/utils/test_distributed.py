"""Evaluation over DDP ranks: unrepeated shares (padding for a rank a tiny split leaves without a
sample), sum/count means, gathered outputs in dataset order.

Two real gloo processes on the CPU (a few seconds), no Lightning: the helpers alone.
"""

import json
import os
import socket

import numpy as np
import pytest
import torch

from cariface.utils.distributed import (PAD, DropPadding, PaddedSet, eval_sampler, gather_objects, interleaved_order,
                                        mean_over_ranks)

# 9 per-image errors: two ranks score 5 and 4 of them, in batches of 2 (3 and 2 batches)
ERRORS = np.array([0.9, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 9.0])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, port: int, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.distributed.init_process_group("gloo", rank=rank, world_size=2)
    try:
        sampler = eval_sampler(list(range(len(ERRORS))))  # world size and rank from the group
        mine = list(sampler)
        batches = [mine[i:i + 2] for i in range(0, len(mine), 2)]
        total, count = 0.0, 0
        for b in batches:
            total += float(ERRORS[b].sum())
            count += len(b)
        mean = mean_over_ranks(torch.tensor([total], dtype=torch.float64), torch.tensor([count]))
        shares = gather_objects([float(ERRORS[i]) for i in mine])
        result = {"indices": mine, "mean": float(mean[0]), "rank_mean": total / count, "shares": shares}
        # a split of one sample for two ranks: rank 1 runs one empty batch and still joins the reduction
        tiny = eval_sampler([7.0])
        data = PaddedSet([7.0]) if tiny.padded else [7.0]
        loader = torch.utils.data.DataLoader(data, sampler=tiny, batch_size=2, collate_fn=DropPadding(list))
        batches = list(loader)
        items = [x for b in batches for x in b]
        tiny_mean = mean_over_ranks(torch.tensor([sum(items)], dtype=torch.float64), torch.tensor([len(items)]))
        result["tiny"] = {"positions": list(tiny), "batches": len(batches), "items": items, "mean": float(tiny_mean[0])}
        with open(os.path.join(out_dir, f"rank{rank}.json"), "w") as f:
            json.dump(result, f)
    finally:
        torch.distributed.destroy_process_group()


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    out = tmp_path_factory.mktemp("ddp")
    # fork: the ranks inherit the imports (spawn would re-import torch in each, tens of seconds on a busy VM)
    torch.multiprocessing.start_processes(_rank_main, args=(_free_port(), str(out)), nprocs=2, join=True,
                                          start_method="fork")
    return [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]


def test_each_sample_scored_once_in_unequal_shares(two_ranks):
    a, b = (r["indices"] for r in two_ranks)
    assert a == [0, 2, 4, 6, 8] and b == [1, 3, 5, 7]  # no padding repeat of sample 0


def test_a_split_smaller_than_the_group_pads_without_repeating(two_ranks):
    a, b = (r["tiny"] for r in two_ranks)
    assert a["positions"] == [0] and b["positions"] == [PAD]
    assert a["batches"] == b["batches"] == 1  # both ranks reach the epoch end's collective calls
    assert a["items"] == [7.0] and b["items"] == []  # the sample is scored once
    assert a["mean"] == b["mean"] == 7.0


def test_mean_over_ranks_is_the_one_process_mean(two_ranks):
    for r in two_ranks:
        assert r["mean"] == pytest.approx(ERRORS.mean(), rel=1e-12)
    # what a mean of the two rank means would have said (the bug the sum/count reduction avoids)
    mean_of_means = np.mean([r["rank_mean"] for r in two_ranks])
    assert abs(mean_of_means - ERRORS.mean()) > 0.05


def test_gathered_shares_return_to_dataset_order(two_ranks):
    shares = two_ranks[1]["shares"]  # every rank receives every share
    assert shares == two_ranks[0]["shares"]
    flat = np.concatenate([np.asarray(s) for s in shares])
    order = np.argsort(interleaved_order([len(s) for s in shares]), kind="stable")
    np.testing.assert_array_equal(flat[order], ERRORS)


def test_single_process_needs_no_group():
    assert eval_sampler(list(range(3))) is None
    assert gather_objects({"x": 1}) == [{"x": 1}]
    m = mean_over_ranks(torch.tensor([6.0, 0.0]), torch.tensor([3, 0]))
    assert m[0].item() == 2.0 and torch.isnan(m[1])
    # 3 samples for 4 ranks: the fourth gets the padding position, read as no sample
    shares = [eval_sampler(list(range(3)), num_replicas=4, rank_=r) for r in range(4)]
    assert [list(sh) for sh in shares] == [[0], [1], [2], [PAD]]
    assert [sh.padded for sh in shares] == [False, False, False, True] and len(shares[3]) == 1
    padded = PaddedSet(["a", "b", "c"])
    assert padded[PAD].__class__.__name__ == "Padding" and padded[2] == "c" and len(padded) == 3
    assert DropPadding(list)([padded[PAD], padded[0]]) == ["a"]
    assert [list(eval_sampler(list(range(5)), num_replicas=2, rank_=r)) for r in range(2)] == [[0, 2, 4], [1, 3]]


def test_module_restores_test_order_from_rank_shares():
    from cariface.model.test_outputs import dataset_positions

    # rank 0 scored positions 0, 2, 4 in batches of 2 and 1; rank 1 scored 1, 3
    shares = [[{"names": ["a", "c"]}, {"names": ["e"]}], [{"names": ["b", "d"]}]]
    pos = dataset_positions(shares)
    assert [p.tolist() for p in pos] == [[0, 2], [4], [1, 3]]
    names = [n for share in shares for p in share for n in p["names"]]
    order = np.argsort(np.concatenate(pos))
    assert [names[i] for i in order] == ["a", "b", "c", "d", "e"]
