"""Start-up: the facade and the predict path import no training stack (fresh interpreters)."""

from __future__ import annotations

import json
import subprocess
import sys

FORBIDDEN_ROOTS = ("lightning", "pytorch_lightning", "lightning_fabric", "hydra", "albumentations")
FORBIDDEN_MODULES = ("cariface.data.datamodule", "cariface.data.dataset", "cariface.model.module",
                     "cariface.utils.checkpoint_io")  # the data module, the LightningModule, Lightning's plugin

PROBE = """
import json, sys
stages = {}
import cariface
stages["cariface"] = sorted(sys.modules)
import cariface.api
stages["cariface.api"] = sorted(sys.modules)
if len(sys.argv) > 1:  # the predict path: a checkpoint into the plain network, one picture through it
    import numpy as np
    pred = cariface.api.Predictor.from_checkpoint(sys.argv[1], refine_passes=1)
    out = pred.predict(np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8), box=(10, 10, 60, 50))
    assert out.landmarks.shape == (68, 2) and out.passes == 2
    stages["predict"] = sorted(sys.modules)
    import cariface.model.module  # the training stack, for the check that the probe would see it
    stages["training"] = sorted(sys.modules)
print(json.dumps(stages))
"""


def _stages(*args: str) -> dict[str, list[str]]:
    res = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _training_stack(modules: list[str]) -> list[str]:
    return [m for m in modules if m.split(".")[0] in FORBIDDEN_ROOTS
            or any(m == f or m.startswith(f + ".") for f in FORBIDDEN_MODULES)]


def test_facade_and_predict_path_import_no_training_stack(tiny_ckpt):
    stages = _stages(str(tiny_ckpt))
    assert set(stages) == {"cariface", "cariface.api", "predict", "training"}
    found = _training_stack(stages.pop("training"))
    assert "lightning" in found and "cariface.model.module" in found  # what the check looks for does show
    for stage, modules in stages.items():
        assert _training_stack(modules) == [], stage
    assert "torch" not in stages["cariface"]  # the package itself is a name and a version
    # the network's modules come with the checkpoint, not with the facade
    assert "cariface.model.network" not in stages["cariface.api"] and "cariface.model.network" in stages["predict"]

