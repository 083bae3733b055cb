"""``CariDataModule``: the LightningDataModule behind ``conf/data/*.yaml``."""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
import numpy as np
from torch.utils.data import DataLoader

from cariface.geometry.landmarks import IBUG68_FLIP
from cariface.utils.distributed import DropPadding, PaddedSet, eval_sampler, world_size
from cariface.utils.run import to_plain

from .dataset import CariDataset, SampleOptions, collate_samples
from .formats import SampleRecord, check_vertex_file, hash_split, read_caricature_data, read_release
from .transforms import AugmentConfig

log = logging.getLogger(__name__)

SOURCES = ("synthetic", "release", "caricature_data")


def _worker_init(worker_id: int) -> None:
    # OpenCV's own thread pool inside forked loader workers oversubscribes the
    # cores and can dead-lock; the workers already run in parallel.
    import cv2
    from lightning.fabric.utilities.seed import pl_worker_init_function

    cv2.setNumThreads(0)
    # Lightning only adds its worker seeding when a loader has no worker_init_fn;
    # keep it, so that workers of different DDP ranks draw different augmentations.
    pl_worker_init_function(worker_id)


class CariDataModule(L.LightningDataModule):
    """Train / val / test loaders for the synthetic world, the CaricatureFace release or Caricature-Data.

    Batches are dicts (docs/architecture.md): ``image`` (B, 3, S, S) float32 ImageNet-normalised,
    ``landmarks`` (B, 68, 2) float32 crop pixels, ``vertices`` (B, V, 3) float32 canonical frame
    (zeros where absent), ``has_vertices`` (B,) bool, ``name`` list[str], ``domain`` list[str],
    ``crop`` (B, 4) float32 ``[x0, y0, side, scale]`` in original-image pixels.

    Args:
        source: "synthetic" | "release" | "caricature_data".
        root: dataset folder (release / caricature_data; for synthetic it overrides the generated one).
        synthetic: settings passed to ``cariface.synth.ensure_dataset`` (source "synthetic").
        cache_root: cache folder for ``ensure_dataset`` (None: its default).
        template: ``Template``, a spec for :func:`cariface.assets.load_template` ("bfm", a folder, an .obj path),
            "dataset" (``ROOT/template`` when it exists, else none) or None.
        use_augmented: keep training samples whose domain is "augmented" (paper ablation 1).
            ``False`` needs samples that say their domain (``meta/STEM.json``, as
            ``cariface.synth`` writes) or ``augmented_list``; otherwise it is refused.
        augmented_list: optional file naming the augmented training samples, one per line
            (the image path relative to ``root``, or its stem); they get domain "augmented".
            For the release and Caricature-Data layouts, which carry no domain.
        batch_size, eval_batch_size: loader batch sizes (eval_batch_size None: batch_size).
        num_workers: loader worker processes.
        image_size: crop side S in pixels.
        crop_scale: crop side / larger side of the landmarks' bounding box.
        crop_jitter: training crop centre jitter, fraction of the side.
        crop_scale_jitter: training crop side jitter, relative.
        crop_mode: "landmarks" (the 1.2 x landmark-box crop) or "full" (whole image, for pre-cropped sets).
        border: "replicate" | "constant" | "reflect" fill outside the image.
        flip_prob: probability of a horizontal flip in training.
        augment: the augmentation block (see ``AugmentConfig``); None or ``enabled: false`` disables it.
        on_bad_sample: "error" raises on a bad sample, "skip" leaves it out and counts it.
        val_fraction: share of training samples held out for validation (hash of the name).
        test_fraction: share of Caricature-Data samples in the test split when there is no test list.
        test_list: optional Caricature-Data test list file.
        pin_memory: DataLoader pin_memory.
    """

    def __init__(
        self,
        source: str = "synthetic",
        root: str | None = None,
        synthetic: dict | None = None,
        cache_root: str | None = None,
        template=None,
        use_augmented: bool = True,
        augmented_list: str | None = None,
        batch_size: int = 32,
        eval_batch_size: int | None = None,
        num_workers: int = 0,
        image_size: int = 224,
        crop_scale: float = 1.2,
        crop_jitter: float = 0.05,
        crop_scale_jitter: float = 0.0,
        crop_mode: str = "landmarks",
        border: str = "replicate",
        flip_prob: float = 0.0,
        augment: dict | None = None,
        on_bad_sample: str = "error",
        val_fraction: float = 0.05,
        test_fraction: float = 0.2,
        test_list: str | None = None,
        pin_memory: bool = False,
    ):
        super().__init__()
        if source not in SOURCES:
            raise ValueError(f"data source must be one of {SOURCES}, got {source!r}")
        if source != "synthetic" and root is None:
            raise ValueError(f"data source {source!r} needs a root folder (data.root=...)")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.source = source
        self._root = None if root is None else Path(root).expanduser()
        self.synthetic = dict(to_plain(synthetic) or {})
        self.cache_root = cache_root
        self._template_spec = to_plain(template)
        self._template = None
        self._template_loaded = False
        self.use_augmented = bool(use_augmented)
        self.augmented_list = None if augmented_list is None else Path(augmented_list).expanduser()
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size or batch_size)
        self.num_workers = int(num_workers)
        aug = to_plain(augment)
        self.train_options = SampleOptions(
            image_size=int(image_size),
            crop_scale=float(crop_scale),
            crop_jitter=float(crop_jitter),
            crop_scale_jitter=float(crop_scale_jitter),
            crop_mode=crop_mode,
            border=border,
            flip_prob=float(flip_prob),
            augment=None if aug is None else AugmentConfig.from_dict(aug),
            on_bad_sample=on_bad_sample,
        )
        self.eval_options = SampleOptions(
            image_size=int(image_size), crop_scale=float(crop_scale), crop_mode=crop_mode, border=border,
            on_bad_sample=on_bad_sample,
        )
        if not 0.0 <= val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
        self.val_fraction = float(val_fraction)
        self.test_fraction = float(test_fraction)
        self.test_list = test_list
        self.pin_memory = bool(pin_memory)
        self.on_bad_sample = on_bad_sample
        self.skipped: list[str] = []
        self.train_set: CariDataset | None = None
        self.val_set: CariDataset | None = None
        self.test_set: CariDataset | None = None
        self._num_vertices: int | None = None

    # ------------------------------------------------------------------ dataset location and template

    @property
    def root(self) -> Path:
        """The dataset folder; for the synthetic source it is generated (once, cached) on first use."""
        if self._root is None:
            try:
                from cariface.synth import ensure_dataset
            except ImportError as err:
                raise ImportError(
                    "data source 'synthetic' needs cariface.synth.ensure_dataset, which is not available"
                ) from err
            self._root = Path(ensure_dataset(self.synthetic, cache_root=self.cache_root))
        return self._root

    def prepare_data(self) -> None:
        """Generate the synthetic dataset if needed (runs on one process only)."""
        if self.source == "synthetic":
            _ = self.root

    @property
    def template(self):
        """The ``Template`` used for flips and meshes, or None (e.g. Caricature-Data without a template)."""
        if not self._template_loaded:
            from cariface.assets.templates import load_template

            spec = self._template_spec
            if spec is None or (isinstance(spec, str) and spec.lower() in ("none", "null", "")):
                tpl = None
            elif isinstance(spec, str):
                if spec == "dataset":
                    folder = self.root / "template"
                    tpl = load_template(folder) if folder.is_dir() else None
                else:
                    tpl = load_template(spec)
            else:
                tpl = spec  # a Template object passed in code
            self._template = tpl
            self._template_loaded = True
        return self._template

    def use_template(self, template) -> None:
        """Use this ``Template`` object (e.g. a checkpoint's) instead of the configured spec; before setup."""
        if self.train_set is not None or self.test_set is not None:
            raise ValueError("use_template must be called before the data module is set up")
        self._template, self._template_loaded, self._num_vertices = template, True, None

    @property
    def num_vertices(self) -> int:
        """V of the meshes: the template's, else the first vertex file's, else 0."""
        if self._num_vertices is None:
            tpl = self.template
            if tpl is not None:
                self._num_vertices = int(tpl.vertices.shape[0])
            else:
                self._num_vertices = self._infer_num_vertices()
        return self._num_vertices

    def _infer_num_vertices(self) -> int:
        if self.source == "caricature_data":
            return 0
        vlist = self.root / "train_vertex.txt"
        if not vlist.is_file():
            vlist = self.root / "test_vertex.txt"
        if not vlist.is_file():
            return 0
        for line in vlist.read_text().splitlines():
            if line.strip():
                p = Path(line.strip())
                return max(check_vertex_file(p if p.is_absolute() else vlist.parent / p, None), 0)
        return 0

    # ------------------------------------------------------------------ splits

    def _read(self, split: str) -> list[SampleRecord]:
        if self.source == "caricature_data":
            recs, skipped = read_caricature_data(
                self.root, split, self.test_fraction, self.test_list, self.on_bad_sample
            )
        else:
            recs, skipped = read_release(
                self.root, split, self.on_bad_sample, self.num_vertices or None, domain=self.source
            )
        if skipped:
            self.skipped.extend(f"{split}/{s}" for s in skipped)
            log.warning(
                "%s split of %s: skipped %d bad sample(s), e.g. %s", split, self.root, len(skipped),
                "; ".join(skipped[:3]),
            )
        return recs

    @property
    def num_skipped(self) -> int:
        """Samples left out at setup (bad landmark/vertex files) with ``on_bad_sample: skip``.

        Images are read lazily; those that fail later are in each dataset's ``bad_images``.
        """
        return len(self.skipped)

    def _dataset(self, records, options) -> CariDataset:
        tpl = self.template
        mirror = None if tpl is None else getattr(tpl, "mirror", None)
        lm_ids = None if tpl is None else getattr(tpl, "landmarks", None)
        if options.flip_prob > 0 and mirror is not None and lm_ids is not None:
            # A flipped mesh must carry landmark k on the mirror of landmark FLIP[k]'s
            # vertex, or flipped samples would pair 2D and 3D labels inconsistently.
            bad = np.nonzero(mirror[lm_ids] != lm_ids[IBUG68_FLIP])[0]
            if bad.size:
                raise ValueError(
                    f"template {tpl.name!r}: mirror map and landmark ids disagree for landmarks "
                    f"{bad[:8].tolist()} (expected mirror[landmarks] == landmarks[IBUG68_FLIP]); set flip_prob: 0"
                )
        # evaluation leaves bad samples out (and counts them) instead of scoring a neighbour twice
        return CariDataset(records, options, self.num_vertices, mirror, substitute_bad=options is self.train_options)

    def setup(self, stage: str | None = None) -> None:
        """Read the list/landmark files of the splits ``stage`` needs ("fit", "validate", "test", "predict")."""
        if stage in (None, "fit", "validate") and self.train_set is None:
            recs = self._read("train")
            if not recs:
                raise ValueError(f"no training samples found in {self.root}")
            if self.augmented_list is not None:
                recs = _mark_augmented(recs, self.augmented_list)
            if not self.use_augmented and all(r.domain == self.source for r in recs):
                raise ValueError(
                    f"use_augmented=false, but the {self.source} training samples in {self.root} do not say "
                    "which are augmented (no meta/STEM.json domains): set data.augmented_list=FILE naming them"
                )
            is_val = hash_split([r.name for r in recs], self.val_fraction, salt="val:")
            val = [r for r, v in zip(recs, is_val) if v]
            train = [r for r, v in zip(recs, is_val) if not v]
            # Validation is carved before the ablation filter so that both arms
            # of the use_augmented ablation are validated on the same samples.
            if not self.use_augmented:
                before = len(train)
                train = [r for r in train if r.domain != "augmented"]
                log.info("use_augmented=false: dropped %d augmented training samples", before - len(train))
                if not train:
                    raise ValueError(f"no training samples left in {self.root} after dropping domain 'augmented'")
            self.train_set = self._dataset(train, self.train_options)
            self.val_set = self._dataset(val, self.eval_options) if val else None
        if stage in (None, "test", "predict", "fit", "validate") and self.test_set is None:
            # For fit/validate the test split is optional (it backs up an empty
            # validation split); test/predict need it.
            if stage in ("test", "predict") or self._has_test_split():
                test = self._read("test")
            else:
                test = []
            self.test_set = self._dataset(test, self.eval_options) if test else None

    def train_vertex_files(self) -> list[Path]:
        """Vertex files of the training split as the loaders use it (validation carved out,
        ``use_augmented`` applied, bad samples skipped), e.g. for the DR PCA. Reads the split if needed.
        """
        if self.train_set is None:
            self.setup("fit")
        return [r.vertex_path for r in self.train_set.records if r.vertex_path is not None]

    def _has_test_split(self) -> bool:
        if self.source == "caricature_data":
            return True
        return (self.root / "test_images.txt").is_file() or (self.root / "test.txt").is_file()

    # ------------------------------------------------------------------ loaders

    def _loader(self, ds: CariDataset, train: bool) -> DataLoader:
        bs = self.batch_size if train else self.eval_batch_size
        # Under DDP each rank scores its own share of an evaluation split, no sample twice
        # (Lightning keeps a distributed sampler it is given; training keeps its default).
        sampler = None if train else eval_sampler(ds)
        collate = collate_samples
        if sampler is not None and sampler.padded:  # a split smaller than the group: this rank gets no sample
            ds, collate = PaddedSet(ds), DropPadding(collate_samples)
        return DataLoader(
            ds,
            batch_size=bs,
            shuffle=train,
            sampler=sampler,
            # Keep every batch full in training (BatchNorm dislikes size-1 batches),
            # unless a rank's share of the set (all of it in one process) is smaller than one batch.
            drop_last=train and -(-len(ds) // world_size()) > bs,
            num_workers=self.num_workers,
            persistent_workers=self.num_workers > 0,
            pin_memory=self.pin_memory,
            worker_init_fn=_worker_init if self.num_workers > 0 else None,
            collate_fn=collate,
        )

    def train_dataloader(self) -> DataLoader:
        if self.train_set is None:
            self.setup("fit")
        return self._loader(self.train_set, True)

    def val_dataloader(self) -> DataLoader:
        """Validation split; the test split when ``val_fraction`` left no validation samples."""
        if self.train_set is None:
            self.setup("validate")
        ds = self.val_set or self.test_set
        if ds is None:
            raise ValueError(f"no validation samples: raise val_fraction or add a test split to {self.root}")
        return self._loader(ds, False)

    def test_dataloader(self) -> DataLoader:
        if self.test_set is None:
            self.setup("test")
        if self.test_set is None:
            raise ValueError(f"no test samples in {self.root}")
        return self._loader(self.test_set, False)

    def predict_dataloader(self) -> DataLoader:
        return self.test_dataloader()


def _mark_augmented(records: list[SampleRecord], list_file: Path) -> list[SampleRecord]:
    """Records named in ``list_file`` (relative image path or stem per line) get domain "augmented"."""
    from dataclasses import replace

    if not list_file.is_file():
        raise FileNotFoundError(f"augmented_list {list_file} not found: expected a file of sample names, one per line")
    listed = {ln.strip() for ln in list_file.read_text().splitlines() if ln.strip()}
    hit = [r.name in listed or Path(r.name).stem in listed for r in records]
    if listed and not any(hit):
        raise ValueError(
            f"augmented_list {list_file}: none of its {len(listed)} names matches a training sample "
            f"(expected image paths relative to the dataset root or their stems, e.g. {records[0].name!r})"
        )
    return [replace(r, domain="augmented") if h else r for r, h in zip(records, hit)]


__all__ = ["CariDataModule", "SOURCES"]
