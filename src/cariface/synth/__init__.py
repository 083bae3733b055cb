"""The synthetic caricature world: exaggerated shapes, painted looks, renders, silhouette-aware labels.

    from cariface.synth import generate_dataset, ensure_dataset
    generate_dataset("out/synth", num_samples=1000, seed=0, workers=2)
    folder = ensure_dataset({"num_samples": 2000, "seed": 0})   # cached by settings

CLI: ``python -m cariface.synth out=DIR num_samples=N seed=S`` (config conf/synth.yaml).
See docs/synthetic.md.
"""

from .dataset import LIST_FILES, default_cache_root, ensure_dataset, generate_dataset, write_sample
from .world import DEFAULT_SETTINGS, GENERATOR_VERSION, Sample, SynthWorld, assignment, merge_settings

__all__ = [
    "DEFAULT_SETTINGS",
    "GENERATOR_VERSION",
    "LIST_FILES",
    "Sample",
    "SynthWorld",
    "assignment",
    "default_cache_root",
    "ensure_dataset",
    "generate_dataset",
    "merge_settings",
    "write_sample",
]
