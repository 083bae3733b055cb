"""task_wrapper always closes loggers; resume lookup rules; checkpoint template round trip."""

import numpy as np
import pytest
from omegaconf import OmegaConf

from cariface.utils.run import resume_checkpoint, task_wrapper


class _Logger:
    def __init__(self):
        self.closed = []

    def finalize(self, status):
        self.closed.append(status)


def test_task_wrapper_closes_loggers_on_error_and_success():
    cfg = OmegaConf.create({"paths": {"output_dir": "/tmp/x"}})
    lg = _Logger()

    @task_wrapper
    def failing(cfg, objects=None):
        objects["loggers"] = [lg]
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        failing(cfg)
    assert lg.closed  # finalised despite the error

    lg2 = _Logger()

    @task_wrapper
    def ok(cfg, objects=None):
        return {"test/nme_iod": 0.1}, {"loggers": [lg2]}

    metrics, objects = ok(cfg)
    assert metrics == {"test/nme_iod": 0.1} and lg2.closed and objects["loggers"] == [lg2]


def test_resume_checkpoint_rules(tmp_path):
    assert resume_checkpoint(None, None, tmp_path) is None
    assert resume_checkpoint(None, "auto", tmp_path) is None  # nothing to resume yet
    last = tmp_path / "checkpoints" / "last.ckpt"
    last.parent.mkdir()
    import torch

    torch.save({"global_step": 3}, last)
    assert resume_checkpoint(None, "auto", tmp_path) == str(last)
    assert resume_checkpoint(str(last), None, "/elsewhere") == str(last)
    start = tmp_path / "start.ckpt"
    torch.save({"global_step": 1}, start)
    assert resume_checkpoint(str(start), None, tmp_path) == str(start)
    # a rerun of a job that started from ckpt_path goes on from its own last.ckpt
    assert resume_checkpoint(str(start), "auto", tmp_path) == str(last)
    with pytest.raises(FileNotFoundError, match="ckpt_path"):
        resume_checkpoint(str(tmp_path / "missing.ckpt"), None, tmp_path)
    with pytest.raises(ValueError, match="resume"):
        resume_checkpoint(None, "sometimes", tmp_path)


def test_template_checkpoint_roundtrip():
    from cariface.geometry.template import template_from_tensors, template_to_tensors
    from cariface.utils.testing import tiny_template

    tpl = tiny_template()
    back = template_from_tensors(template_to_tensors(tpl))
    np.testing.assert_array_equal(back.vertices, tpl.vertices)
    np.testing.assert_array_equal(back.faces, tpl.faces)
    np.testing.assert_array_equal(back.contour_candidates, tpl.contour_candidates)
    assert back.name == tpl.name
