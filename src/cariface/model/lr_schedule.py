"""Learning-rate schedules over the training steps (``model.lr_schedule``).

The paper trains at a constant rate (Adam, 1e-4), which stays the default. For the
longer sim-to-real runs a rate that decays to a small fraction at the end lets the
last steps average out the noise of batches of 16, so the final weights are the
best ones. ``cosine`` decays from the first step; ``wsd`` (warm-up, stable, decay) keeps
the rate constant until ``decay_from`` of the run and then falls linearly, so an
under-trained model keeps learning at full rate for most of the run (at the demo's 400
steps ``cosine`` was worse than a constant rate: docs/sim2real.md).
"""

from __future__ import annotations

import math
from typing import Any

import torch

LR_SCHEDULES = ("constant", "cosine", "wsd")
LR_DEFAULTS = {"kind": "constant", "warmup_steps": 0, "final_ratio": 0.05, "decay_from": 0.8}


def check_lr_schedule(node: dict | None) -> dict[str, Any]:
    """The full, validated ``model.lr_schedule`` node (defaults filled in).

    Raises:
        ValueError: an unknown key or kind, a negative warm-up, a final ratio outside [0, 1].
    """
    node = {**LR_DEFAULTS, **(dict(node) if node else {})}
    unknown = set(node) - set(LR_DEFAULTS)
    if unknown:
        raise ValueError(f"unknown model.lr_schedule settings {sorted(unknown)}; known: {sorted(LR_DEFAULTS)}")
    if node["kind"] not in LR_SCHEDULES:
        raise ValueError(f"model.lr_schedule.kind must be one of {LR_SCHEDULES}, got {node['kind']!r}")
    if int(node["warmup_steps"]) < 0:
        raise ValueError(f"model.lr_schedule.warmup_steps must be >= 0, got {node['warmup_steps']!r}")
    for key in ("final_ratio", "decay_from"):
        if not 0.0 <= float(node[key]) <= 1.0:
            raise ValueError(f"model.lr_schedule.{key} must be in [0, 1], got {node[key]!r}")
    return {"kind": str(node["kind"]), "warmup_steps": int(node["warmup_steps"]),
            "final_ratio": float(node["final_ratio"]), "decay_from": float(node["decay_from"])}


def lr_factor(step: int, total_steps: int, kind: str = "cosine", warmup_steps: int = 0,
              final_ratio: float = 0.05, decay_from: float = 0.8) -> float:
    """Multiplier of the base rate at optimiser step ``step`` (0-based) of ``total_steps``.

    Linear warm-up from ``1 / (warmup_steps + 1)`` to 1 over the first ``warmup_steps``
    steps; then ``cosine`` falls from 1 to ``final_ratio`` at the last step; ``wsd`` stays
    at 1 until step ``decay_from * (total_steps - 1)`` and falls linearly to
    ``final_ratio`` at the last step; both stay at the floor beyond it. ``constant``
    stays at 1.
    """
    if step < warmup_steps:
        return (step + 1) / (warmup_steps + 1)
    if kind == "constant":
        return 1.0
    last = max(1, total_steps - 1)
    if kind == "wsd":
        start = max(float(warmup_steps), decay_from * last)
        if step <= start:
            return 1.0
        t = min(1.0, (step - start) / max(1e-9, last - start))
        return 1.0 - (1.0 - final_ratio) * t
    span = max(1, last - warmup_steps)
    t = min(1.0, (step - warmup_steps) / span)
    return final_ratio + (1.0 - final_ratio) * 0.5 * (1.0 + math.cos(math.pi * t))


def build_scheduler(optimizer: torch.optim.Optimizer, node: dict[str, Any], total_steps: int):
    """A per-step LambdaLR for ``node`` (see :func:`check_lr_schedule`), or None for a constant rate without warm-up.

    Raises:
        ValueError: a decaying schedule without a positive ``total_steps`` (``trainer.max_steps``).
    """
    if node["kind"] == "constant" and node["warmup_steps"] == 0:
        return None
    if node["kind"] != "constant" and int(total_steps) <= 0:
        raise ValueError(f"model.lr_schedule.kind={node['kind']!r} needs trainer.max_steps > 0 "
                         f"(the schedule's length), got {total_steps}")
    args = (int(total_steps), node["kind"], node["warmup_steps"], node["final_ratio"], node["decay_from"])
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(step, *args))
