"""Dataset formats (readers), the face crop, augmentation and the LightningDataModule.

See docs/data.md for the layouts and the ``conf/data`` options.
"""

from .crop import (
    crop_from_box,
    crop_from_landmarks,
    crop_full_image,
    crop_landmarks,
    crop_matrix,
    make_crop,
    square_from_box,
    square_from_landmarks,
    uncrop_landmarks,
    warp_crop,
)
from .datamodule import CariDataModule
from .dataset import CariDataset, SampleOptions
from .formats import (
    BadSampleError,
    SampleRecord,
    hash_split,
    read_caricature_data,
    read_image,
    read_landmarks,
    read_reference_testset,
    read_release,
    read_vertices,
    write_landmarks,
    write_release_lists,
    write_vertices,
)
from .inference import prepare_image
from .transforms import AugmentConfig, build_augmentation, hflip_sample, mirror_vertices, to_image, to_tensor

__all__ = [
    "AugmentConfig",
    "BadSampleError",
    "CariDataModule",
    "CariDataset",
    "SampleOptions",
    "SampleRecord",
    "build_augmentation",
    "crop_from_box",
    "crop_from_landmarks",
    "crop_full_image",
    "crop_landmarks",
    "crop_matrix",
    "hash_split",
    "hflip_sample",
    "make_crop",
    "mirror_vertices",
    "prepare_image",
    "read_caricature_data",
    "read_image",
    "read_landmarks",
    "read_reference_testset",
    "read_release",
    "read_vertices",
    "square_from_box",
    "square_from_landmarks",
    "to_image",
    "to_tensor",
    "uncrop_landmarks",
    "warp_crop",
    "write_landmarks",
    "write_release_lists",
    "write_vertices",
]
