"""The paper's loss-weight schedule as a Lightning callback.

lambda_ver stays at ``lambda_ver`` (1); lambda_lan is ``lambda_lan_start``
(1e-5) for the first ``switch_step`` optimiser steps (1000) and
``lambda_lan_end`` (1e-3) afterwards: the vertex term shapes the mesh first,
then the landmark term takes a larger share. The step counted is
``trainer.global_step`` before the batch, so steps 0..switch_step-1 use the
start value and step switch_step the end value. Both weights are logged every
step as ``train/lambda_ver`` and ``train/lambda_lan``.
"""

from __future__ import annotations

import lightning as L


class LambdaSchedule(L.Callback):
    """Sets ``pl_module.lambda_ver`` / ``pl_module.lambda_lan`` before every training batch.

    Args:
        lambda_ver: weight of E_ver (constant).
        lambda_lan_start: weight of E_lan before ``switch_step``.
        lambda_lan_end: weight of E_lan from ``switch_step`` on.
        switch_step: optimiser step (global_step) at which lambda_lan switches.
    """

    def __init__(self, lambda_ver: float = 1.0, lambda_lan_start: float = 1e-5, lambda_lan_end: float = 1e-3,
                 switch_step: int = 1000):
        for name, val in (("lambda_ver", lambda_ver), ("lambda_lan_start", lambda_lan_start),
                          ("lambda_lan_end", lambda_lan_end)):
            if not float(val) >= 0:
                raise ValueError(f"LambdaSchedule {name} must be >= 0, got {val}")
        if int(switch_step) < 0:
            raise ValueError(f"LambdaSchedule switch_step must be >= 0, got {switch_step}")
        self.lambda_ver = float(lambda_ver)
        self.lambda_lan_start = float(lambda_lan_start)
        self.lambda_lan_end = float(lambda_lan_end)
        self.switch_step = int(switch_step)

    def values_at(self, step: int) -> tuple[float, float]:
        """(lambda_ver, lambda_lan) used at optimiser step ``step``."""
        return self.lambda_ver, (self.lambda_lan_start if step < self.switch_step else self.lambda_lan_end)

    def _apply(self, pl_module, step: int) -> None:
        pl_module.lambda_ver, pl_module.lambda_lan = self.values_at(step)

    def on_fit_start(self, trainer, pl_module) -> None:
        self._apply(pl_module, trainer.global_step)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        self._apply(pl_module, trainer.global_step)
        bs = batch["image"].shape[0] if isinstance(batch, dict) and "image" in batch else None
        pl_module.log("train/lambda_ver", pl_module.lambda_ver, on_step=True, on_epoch=False, batch_size=bs)
        pl_module.log("train/lambda_lan", pl_module.lambda_lan, on_step=True, on_epoch=False, batch_size=bs)
