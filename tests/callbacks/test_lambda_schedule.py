"""LambdaSchedule: switches exactly at the configured optimiser step and logs both weights."""

import csv

import lightning as L
import pytest
import torch
from lightning.pytorch.loggers import CSVLogger
from torch.utils.data import DataLoader, Dataset

from cariface.callbacks.lambda_schedule import LambdaSchedule


class _Data(Dataset):
    def __len__(self):
        return 8

    def __getitem__(self, i):
        return {"image": torch.randn(3, 4, 4)}


class _Module(L.LightningModule):
    """Records the weights it trains with at every step."""

    def __init__(self):
        super().__init__()
        self.lin = torch.nn.Linear(48, 1)
        self.lambda_ver, self.lambda_lan = -1.0, -1.0
        self.seen = {}

    def training_step(self, batch, batch_idx):
        self.seen[self.trainer.global_step] = (self.lambda_ver, self.lambda_lan)
        return self.lin(batch["image"].flatten(1)).square().mean()

    def configure_optimizers(self):
        return torch.optim.SGD(self.parameters(), lr=0.01)


def test_lambda_switches_at_step_k_and_is_logged(tmp_path):
    k = 3
    mod = _Module()
    trainer = L.Trainer(max_steps=6, accelerator="cpu", logger=CSVLogger(tmp_path, name="", version=""),
                        log_every_n_steps=1, enable_progress_bar=False, enable_model_summary=False,
                        enable_checkpointing=False,
                        callbacks=[LambdaSchedule(lambda_ver=1.0, lambda_lan_start=1e-5, lambda_lan_end=1e-3,
                                                  switch_step=k)])
    trainer.fit(mod, DataLoader(_Data(), batch_size=2))
    assert mod.seen[k - 1] == (1.0, 1e-5)
    assert mod.seen[k] == (1.0, 1e-3)
    assert all(v[1] == (1e-5 if s < k else 1e-3) for s, v in mod.seen.items())
    rows = list(csv.DictReader(open(tmp_path / "metrics.csv")))
    logged = {int(r["step"]): float(r["train/lambda_lan"]) for r in rows if r.get("train/lambda_lan")}
    assert logged[k - 1] == pytest.approx(1e-5) and logged[k] == pytest.approx(1e-3)
    assert all(float(r["train/lambda_ver"]) == 1.0 for r in rows if r.get("train/lambda_ver"))


def test_lambda_schedule_validates():
    with pytest.raises(ValueError, match="switch_step"):
        LambdaSchedule(switch_step=-1)
    with pytest.raises(ValueError, match="lambda_lan_end"):
        LambdaSchedule(lambda_lan_end=float("nan"))
    assert LambdaSchedule(switch_step=10).values_at(9) == (1.0, 1e-5)
    assert LambdaSchedule(switch_step=10).values_at(10) == (1.0, 1e-3)
