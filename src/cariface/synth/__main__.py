"""``python -m cariface.synth out=DIR num_samples=N seed=S [key=value ...]`` (Hydra, conf/synth.yaml)."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from .dataset import generate_dataset


@hydra.main(config_path="../conf", config_name="synth", version_base="1.3")
def main(cfg: DictConfig) -> None:
    """Generate a synthetic dataset as the config says and print where it went."""
    c = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(c, dict)  # a mapping config by construction
    c.pop("hydra", None)
    out = c.pop("out")
    if out is None:
        raise ValueError("out=DIR is required: the folder to write the dataset into")
    num = c.pop("num_samples")
    seed = c.pop("seed")
    progress = bool(c.pop("progress", True))
    force = bool(c.pop("force", False))
    path = generate_dataset(out, num, seed, progress=progress, force=force, **c)
    print(path)


if __name__ == "__main__":
    main()
