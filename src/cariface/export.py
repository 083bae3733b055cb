"""``python -m cariface.export ckpt_path=CKPT out=model.onnx``: the landmark network for ONNX Runtime.

The graph (:class:`cariface.model.landmark_graph.LandmarkGraph`) maps a batch of
normalised crops ``image`` (B, 3, S, S) float32 to ``landmarks`` (B, 68, 2) crop
pixels, ``pose`` (B, 6) and ``ids`` (B, 68) landmark vertex ids. The checkpoint's
input spec (crop size and rule, normalisation) is stored in the model's metadata
(``cariface_input``, JSON), so a runtime without cariface can prepare crops.
:class:`OnnxLandmarks` runs it; the full mesh stays on the torch path.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig

from cariface.model.checkpoint import load_checkpoint, load_network, network_from_checkpoint
from cariface.model.input_spec import INPUT_KEY, InputSpec
from cariface.model.landmark_graph import LandmarkGraph
from cariface.utils.files import atomic_path

log = logging.getLogger("cariface.export")


ROW_DTYPES = {"float32": torch.float32, "float64": torch.float64}


def export_onnx(ckpt_path: str | Path, out: str | Path, opset: int = 17, dtype: str = "float32") -> Path:
    """Write the landmark graph of a checkpoint as ONNX (atomically).

    Args:
        ckpt_path: training checkpoint.
        out: the .onnx file.
        opset: ONNX operator set.
        dtype: of the constant solve rows and their product, "float32" or "float64".
            ONNX Runtime has no fast double matrix product, so the float64 product takes most
            of the graph's time, while float32 moves the sub-mesh by float round-off only
            (figures: docs/benchmarks.md).
    Returns:
        the path written.
    """
    if dtype not in ROW_DTYPES:
        raise ValueError(f"dtype must be one of {sorted(ROW_DTYPES)}, got {dtype!r}")
    import onnx  # optional: the export extra

    ckpt = load_checkpoint(ckpt_path)
    spec = InputSpec.from_checkpoint(ckpt)
    graph = LandmarkGraph(network_from_checkpoint(ckpt, f"checkpoint {ckpt_path}"), ROW_DTYPES[dtype]).eval()
    x = torch.zeros(2, 3, spec.image_size, spec.image_size)
    with atomic_path(out) as tmp, torch.no_grad():
        torch.onnx.export(graph, (x,), str(tmp), input_names=["image"], output_names=["landmarks", "pose", "ids"],
                          dynamic_axes={"image": {0: "batch"}, "landmarks": {0: "batch"}, "pose": {0: "batch"},
                                        "ids": {0: "batch"}}, opset_version=int(opset), dynamo=False)
        m = onnx.load(str(tmp))
        for key, val in ((INPUT_KEY, json.dumps(spec.to_dict())), ("checkpoint", str(ckpt_path))):
            entry = m.metadata_props.add()
            entry.key, entry.value = key, val
        onnx.save(m, str(tmp))
    log.info("wrote %s (%d constant solve rows)", out, graph.num_rows)
    return Path(out)


class OnnxLandmarks:
    """ONNX Runtime session of an exported landmark graph.

    Args:
        path: the .onnx file.
        threads: intra-op threads (0: ONNX Runtime's default, all cores).
    """

    def __init__(self, path: str | Path, threads: int = 0):
        import onnxruntime as ort  # optional: the export extra

        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"ONNX model {p} does not exist")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        self.session = ort.InferenceSession(str(p), opts, providers=["CPUExecutionProvider"])
        meta = self.session.get_modelmeta().custom_metadata_map
        if INPUT_KEY not in meta:
            raise ValueError(f"{p} has no {INPUT_KEY} metadata: expected a model written by cariface.export")
        self.spec = InputSpec.from_dict(json.loads(meta[INPUT_KEY]))

    def __call__(self, image) -> dict[str, np.ndarray]:
        """Crops (B, 3, S, S) float32 normalised -> dict(landmarks (B, 68, 2) crop px, pose (B, 6), ids (B, 68))."""
        x = image.detach().cpu().numpy() if isinstance(image, torch.Tensor) else np.asarray(image)
        S = self.spec.image_size
        if x.ndim != 4 or x.shape[1:] != (3, S, S):
            raise ValueError(f"ONNX landmark model expects (B, 3, {S}, {S}) crops, got {x.shape}")
        lm, pose, ids = self.session.run(None, {"image": np.ascontiguousarray(x, dtype=np.float32)})
        return {"landmarks": lm, "pose": pose, "ids": ids}


def max_landmark_difference(ckpt_path: str | Path, onnx_path: str | Path, x: torch.Tensor) -> float:
    """Largest |landmark| difference (crop px) between ONNX Runtime and the torch Predictor path on crops ``x``."""
    ref = load_network(ckpt_path).infer(x).landmarks.double().numpy()
    return float(np.abs(OnnxLandmarks(onnx_path)(x)["landmarks"] - ref).max())


@hydra.main(config_path="conf", config_name="export", version_base="1.3")
def main(cfg: DictConfig) -> None:
    path = export_onnx(cfg.ckpt_path, cfg.out, int(cfg.opset), str(cfg.get("dtype", "float32")))
    if cfg.get("check", True):
        S = OnnxLandmarks(path).spec.image_size
        x = torch.randn(4, 3, S, S, generator=torch.Generator().manual_seed(0))
        log.info("ONNX Runtime vs torch on 4 random crops: max landmark difference %.2e px",
                 max_landmark_difference(cfg.ckpt_path, path, x))


if __name__ == "__main__":
    main()
