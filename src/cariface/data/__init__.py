"""Dataset formats (readers), the face crop, augmentation and the LightningDataModule.

See docs/data.md for the layouts and the ``conf/data`` options. The names below load with
their submodule on first use: ``cariface.data.crop`` or ``.formats`` (what prediction needs)
import without the data module, which pulls Lightning.
"""

import importlib

_LAZY = {
    **dict.fromkeys(["crop_from_box", "crop_from_landmarks", "crop_full_image", "crop_landmarks", "crop_matrix",
                     "make_crop", "square_from_box", "square_from_landmarks", "uncrop_landmarks", "warp_crop"], "crop"),
    "CariDataModule": "datamodule",
    **dict.fromkeys(["CariDataset", "SampleOptions"], "dataset"),
    **dict.fromkeys(["BadSampleError", "SampleRecord", "hash_split", "read_caricature_data", "read_image",
                     "read_landmarks", "read_reference_testset", "read_release", "read_vertices", "write_landmarks",
                     "write_release_lists", "write_vertices"], "formats"),
    **dict.fromkeys(["AugmentConfig", "build_augmentation", "hflip_sample", "mirror_vertices", "to_image",
                     "to_tensor"], "transforms"),
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = sorted(_LAZY)
