"""Test-only Lightning callbacks that the reliability runs add through the config (``+callbacks.NAME=...``)."""

from __future__ import annotations

from pathlib import Path

import lightning as L


class CrashAtStep(L.Callback):
    """Raise RuntimeError before the optimiser step ``step`` + 1 (a crash after step ``step``'s validation)."""

    def __init__(self, step: int):
        self.step = int(step)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.step:
            raise RuntimeError(f"simulated crash after step {self.step}")


class StepBeacon(L.Callback):
    """Writes the global step to ``path`` after every training batch (so a test knows training runs)."""

    def __init__(self, path: str):
        self.path = Path(path)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.path.write_text(str(trainer.global_step))


class SigtermAtStep(L.Callback):
    """Sends this process SIGTERM after optimiser step ``step`` (Lightning's handler is installed by then)."""

    def __init__(self, step: int):
        self.step = int(step)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if trainer.global_step == self.step:
            import os
            import signal

            os.kill(os.getpid(), signal.SIGTERM)


class KillOnce(L.Callback):
    """SIGKILLs this process after optimiser step ``step`` of job ``job`` (== ``at_job``), once.

    The first kill creates ``flag``; a rerun of the same command finds it and trains on, so one
    command line both dies and then continues. SIGKILL runs no handler: what is left on disk is
    what a killed job leaves.
    """

    def __init__(self, step: int, flag: str, job=0, at_job=0):
        self.step, self.flag, self.hit = int(step), Path(flag), str(job) == str(at_job)

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.hit and trainer.global_step == self.step and not self.flag.exists():
            import os
            import signal

            self.flag.write_text(str(self.step))
            os.kill(os.getpid(), signal.SIGKILL)


class CrashOnceInTest(L.Callback):
    """Raises RuntimeError when testing starts, unless ``flag`` exists (which the first crash creates)."""

    def __init__(self, flag: str):
        self.flag = Path(flag)

    def on_test_start(self, trainer, pl_module):
        if not self.flag.exists():
            self.flag.write_text("crashed")
            raise RuntimeError("simulated crash in the test")


class FitStartLog(L.Callback):
    """Appends the global step at which each fit starts training to ``path`` (one line per fit)."""

    def __init__(self, path: str):
        self.path = Path(path)

    def on_train_start(self, trainer, pl_module):
        with self.path.open("a") as fh:
            fh.write(f"{trainer.global_step}\n")
