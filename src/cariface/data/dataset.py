"""The torch Dataset that turns sample records into network-ready samples."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset, default_collate

from .context import random_context_mask
from .crop import (MOSTLY_OUTSIDE, border_flag, check_face_in_image, crop_from_landmarks, crop_full_image,
                   crop_landmarks, make_crop, square_from_landmarks)
from .formats import BadSampleError, SampleRecord, read_image, read_vertices, skip_reason
from .transforms import AugmentConfig, apply_augmentation, build_augmentation, hflip_sample, to_tensor

log = logging.getLogger(__name__)


@dataclass
class SampleOptions:
    """How records become samples (train vs eval differ only in these values)."""

    image_size: int = 224
    crop_scale: float = 1.2
    crop_jitter: float = 0.0  # fraction of the crop side
    crop_scale_jitter: float = 0.0
    crop_mode: str = "landmarks"  # landmarks | full
    border: str = "replicate"
    flip_prob: float = 0.0
    augment: AugmentConfig | None = None
    on_bad_sample: str = "error"  # error | skip

    def __post_init__(self):
        if self.crop_mode not in ("landmarks", "full"):
            raise ValueError(f"crop_mode must be 'landmarks' or 'full', got {self.crop_mode!r}")
        if self.on_bad_sample not in ("error", "skip"):
            raise ValueError(f"on_bad_sample must be 'error' or 'skip', got {self.on_bad_sample!r}")
        if not 0.0 <= self.flip_prob <= 1.0:
            raise ValueError(f"flip_prob must be in [0, 1], got {self.flip_prob}")
        if self.image_size < 8:
            raise ValueError(f"image_size must be >= 8 pixels, got {self.image_size}")
        if not self.crop_scale > 0:
            raise ValueError(f"crop_scale must be > 0, got {self.crop_scale}")
        if not (0 <= self.crop_jitter < 0.5 and 0 <= self.crop_scale_jitter < 1):
            raise ValueError(
                f"crop_jitter must be in [0, 0.5) and crop_scale_jitter in [0, 1), "
                f"got {self.crop_jitter}, {self.crop_scale_jitter}"
            )
        border_flag(self.border)  # ValueError naming the allowed values

    @property
    def random(self) -> bool:
        aug = self.augment is not None and self.augment.enabled
        return aug or self.flip_prob > 0 or self.crop_jitter > 0 or self.crop_scale_jitter > 0


class CariDataset(Dataset):
    """Samples of one split.

    Each item is a dict: ``image`` (3, S, S) float32 ImageNet-normalised, ``landmarks``
    (68, 2) float32 crop pixels, ``vertices`` (V, 3) float32 canonical frame (zeros when
    absent), ``has_vertices`` () bool, ``name`` str, ``domain`` str, ``crop`` (4,) float32
    ``[x0, y0, side, scale]`` (the crop before augmentation, in original-image pixels).

    Randomness: when the options are random, each item draws one seed from torch's global
    generator (per DataLoader worker, torch seeds it from the loader's base seed), so
    ``lightning.seed_everything`` / ``torch.manual_seed`` make batches reproducible.

    Bad samples (``on_bad_sample="skip"``): an image that fails to load, or whose
    landmarks lie wholly outside it, is remembered in ``bad_images`` (per process:
    with workers each worker keeps its own). With ``substitute_bad`` (training) the
    next index is returned in its place, so batches keep their size; without it
    (evaluation) a :class:`SkippedSample` is returned, which :func:`collate_samples`
    drops from the batch and lists under ``batch["skipped"]``, so that no image is
    scored twice and reports can count what they left out.
    """

    def __init__(
        self,
        records: list[SampleRecord],
        options: SampleOptions,
        num_vertices: int = 0,
        mirror: np.ndarray | None = None,
        substitute_bad: bool = True,
    ):
        self.records = list(records)
        self.substitute_bad = bool(substitute_bad)
        self._warned_outside: set[int] = set()
        self.options = options
        self.num_vertices = int(num_vertices)
        self.mirror = None if mirror is None else np.asarray(mirror, dtype=np.int64)
        self.bad_images: dict[int, str] = {}
        self._aug = build_augmentation(options.augment) if options.augment is not None else None
        has_v = any(r.vertex_path is not None for r in self.records)
        if options.flip_prob > 0 and has_v and self.mirror is None:
            raise ValueError(
                "flip_prob > 0 but the template has no mirror map, so meshes cannot be flipped: "
                "set flip_prob: 0 or use a template with a mirror map"
            )
        if self.mirror is not None and self.num_vertices and self.mirror.shape != (self.num_vertices,):
            raise ValueError(f"template mirror map has shape {self.mirror.shape}, expected ({self.num_vertices},)")

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, index: int) -> dict | SkippedSample:
        if not self.substitute_bad:
            return self._load_or_skip(index)
        n = len(self.records)
        for attempt in range(n):
            i = (index + attempt) % n
            if i in self.bad_images:
                continue
            try:
                return self.load(i)
            except (BadSampleError, FileNotFoundError) as err:
                if self.options.on_bad_sample != "skip":
                    raise
                self.bad_images[i] = str(err)
                log.warning("skipping bad sample %s (%d skipped so far): %s", self.records[i].name,
                            len(self.bad_images), err)
        raise ValueError(f"every one of the {n} samples failed to load; first: {next(iter(self.bad_images.values()))}")

    def _load_or_skip(self, index: int) -> dict | SkippedSample:
        rec = self.records[index]
        if index in self.bad_images:
            return SkippedSample(rec.name, skip_reason_of(self.bad_images[index]), self.bad_images[index])
        try:
            return self.load(index)
        except (BadSampleError, FileNotFoundError) as err:
            if self.options.on_bad_sample != "skip":
                raise
            reason = skip_reason(err)
            self.bad_images[index] = f"{reason}: {err}"
            log.warning("leaving out bad sample %s (%s): %s", rec.name, reason, err)
            return SkippedSample(rec.name, reason, str(err))

    def _check_region(self, index: int, image: np.ndarray) -> None:
        """FaceOutsideImageError when the landmarks miss the image; a warning when most of the crop is outside."""
        rec, opt = self.records[index], self.options
        lm = np.asarray(rec.landmarks, dtype=np.float64)
        h, w = image.shape[:2]
        if opt.crop_mode == "landmarks":  # the un-jittered crop: what the sample is meant to show
            crop = make_crop(*square_from_landmarks(lm, opt.crop_scale), opt.image_size)
        else:
            crop = make_crop((w - 1) / 2, (h - 1) / 2, float(max(h, w)), opt.image_size)
        inside = check_face_in_image([*lm.min(0), *lm.max(0)], crop, h, w,
                                     f"sample {rec.name} (image {rec.image_path})")
        if inside < MOSTLY_OUTSIDE and index not in self._warned_outside:
            self._warned_outside.add(index)
            log.warning("sample %s: only %.0f %% of its crop lies inside the %dx%d image %s (the rest is border fill)",
                        rec.name, 100 * inside, w, h, rec.image_path)

    def load(self, index: int, seed: int | None = None) -> dict:
        """Item ``index`` without the skip logic; ``seed`` overrides the drawn per-sample seed."""
        rec = self.records[index]
        opt = self.options
        if seed is None:
            seed = int(torch.randint(0, 2**31 - 1, ()).item()) if opt.random else 0
        rng = np.random.default_rng(seed)
        image = read_image(rec.image_path)
        self._check_region(index, image)
        if opt.crop_mode == "landmarks":
            crop_img, lm, crop = crop_from_landmarks(
                image, rec.landmarks, opt.crop_scale, opt.image_size, opt.crop_jitter, opt.crop_scale_jitter,
                rng, opt.border,
            )
        else:
            crop_img, crop = crop_full_image(image, opt.image_size, opt.border)
            lm = crop_landmarks(rec.landmarks, crop)
        crop_img, lm = apply_augmentation(self._aug, crop_img, lm, int(rng.integers(2**31 - 1)))
        verts = None
        if rec.vertex_path is not None:
            verts = read_vertices(rec.vertex_path, self.num_vertices or None)
        if opt.flip_prob > 0 and rng.random() < opt.flip_prob:
            crop_img, lm, verts = hflip_sample(crop_img, lm, verts, self.mirror)
        ctx = opt.augment
        # drawn last and only when on, so the streams of the other augmentations are unchanged
        if ctx is not None and ctx.enabled and ctx.context_p > 0 and rng.random() < ctx.context_p:
            crop_img = random_context_mask(crop_img, lm, rng, ctx.context_keep, ctx.context_shift)
        if verts is None:
            verts_t = torch.zeros(self.num_vertices, 3, dtype=torch.float32)
        else:
            verts_t = torch.from_numpy(verts.astype(np.float32))
        return {
            "image": to_tensor(crop_img),
            "landmarks": torch.from_numpy(lm.astype(np.float32)),
            "vertices": verts_t,
            "has_vertices": torch.tensor(rec.vertex_path is not None),
            "name": rec.name,
            "domain": rec.domain,
            "crop": torch.from_numpy(crop.astype(np.float32)),
        }


@dataclass(frozen=True)
class SkippedSample:
    """What an evaluation dataset returns for a sample it leaves out (see :func:`collate_samples`)."""

    name: str
    reason: str  # missing_file | unreadable | outside_image (cariface.data.formats.skip_reason)
    detail: str


def skip_reason_of(message: str) -> str:
    """The reason prefix of a ``bad_images`` entry ("reason: detail")."""
    return message.split(":", 1)[0]


def collate_samples(items: list) -> dict:
    """``default_collate`` of the samples that loaded; ``skipped``: the left-out ones.

    Returns:
        the batch dict of the loaded samples (no ``image`` key when none loaded) plus
        ``skipped``: list of ``{"name", "reason", "detail"}`` dicts (only when some were left out).
    """
    good = [it for it in items if not isinstance(it, SkippedSample)]
    batch = default_collate(good) if good else {}
    skipped = [{"name": it.name, "reason": it.reason, "detail": it.detail}
               for it in items if isinstance(it, SkippedSample)]
    if skipped:
        batch["skipped"] = skipped
    return batch
