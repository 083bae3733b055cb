"""The synthetic caricature world: settings, per-sample randomness, and samples in memory.

Every sample's random numbers come from ``SeedSequence(seed, spawn_key=(index,))``
(separate child streams for shape, pose and look; the optional teeth and fringe draw from
streams of their own, ``default_rng([seed, index, 0x7EE7])`` and ``[seed, index, 0xF41]``),
so a sample depends only on (seed, index, settings), never on the number of workers or on which samples
were made before. Shapes are decoded in fixed chunks of ``batch_size``
consecutive indices (the sparse solve is fastest batched).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from cariface.assets import FaceModel, load_face_model
from cariface.assets.conventions import CONTOUR_TOPS, with_contour_top
from cariface.geometry import camera
from cariface.geometry.template import Template
from cariface.utils.files import cache_root

from .accessories import ACCESSORIES_OFF, draw_accessories
from .fringe import FRINGE_OFF, FRINGE_STREAM, draw_fringe
from .labels import extend_candidates, landmark_labels
from .head_extras import BODY_PLAIN, HEAD_DEFAULT, head_extras
from .looks import LOOKS, PaintLayout, background, finish, paint_map, sample_look, sample_shading
from .render import RenderMesh, get_renderer
from .shapes import DOMAINS, ShapeSampler, exaggeration_from_dict
from .teeth import TEETH_OFF, MouthPatchMesh, paint_teeth

GENERATOR_VERSION = "synth-3"  # synth-3: head knobs (hair volume, ears), open mouths; synth-2 knobs reproduce synth-2

DEFAULT_SETTINGS: dict = {
    "face_model": None,
    "basis_cache": True,
    "image_size": 224,
    "test_fraction": 0.1,
    "artist_fraction": 0.75,
    "workers": 1,
    "batch_size": 64,
    "image_format": "jpg",
    "jpeg_quality": 95,
    "png_compression": 1,
    "encode": "basis",
    "paint_size": 256,
    "contour_threshold": 0.05,
    "contour_front": 0.15,
    # where contour points 0-2 / 14-16 sit (cariface.assets.conventions): template (the BFM's
    # points) | eye_corner (the 300-W convention); the model trains on the template written with the set
    "contour_top": "template",
    "max_rotation": 1.0,
    "max_log_stretch": 1.0,
    "pose": {
        "yaw_std": 30.0, "max_yaw": 60.0,
        "pitch_std": 10.0, "max_pitch": 25.0,
        "roll_std": 8.0, "max_roll": 20.0,
        "fill": [0.5, 0.9],
        "jitter": 0.08,
    },
    "looks": {
        "artist": {"painted": 0.45, "cel": 0.3, "ink": 0.25},
        "augmented": {"photo": 0.85, "painted": 0.15},
    },
    "exaggeration": {"artist": {}, "augmented": {}},
    # hair, ears and forehead behind the face (synth-2 had hair 1.0-1.15 and 0.9-1.1, no ears)
    "head": dict(HEAD_DEFAULT),
    # neck and clothes (experiments set shorter necks, collars and suits)
    "body": dict(BODY_PLAIN),
    # glasses and hats in front of the face (cariface.synth.accessories), off unless an experiment sets them
    "accessories": dict(ACCESSORIES_OFF),
    # rows of teeth painted in open mouths (cariface.synth.teeth), off unless an experiment sets them
    "teeth": dict(TEETH_OFF),
    # fringes over the forehead (cariface.synth.fringe), off unless an experiment sets them
    "fringe": dict(FRINGE_OFF),
}
IMAGE_FORMATS = ("jpg", "png")
# settings that change no sample (excluded from the cache key)
RUNTIME_KEYS = ("workers", "basis_cache")
# settings added after a generator version, left out of the cache key at their default so
# the sets made before them keep their keys
LATE_DEFAULTS = {"contour_top": "template", "body": dict(BODY_PLAIN), "accessories": dict(ACCESSORIES_OFF),
                 "teeth": dict(TEETH_OFF), "fringe": dict(FRINGE_OFF)}
def default_cache_root() -> Path:
    """Where synthetic sets are cached: ``cache_root()/synth`` (see :mod:`cariface.utils.files`)."""
    return cache_root() / "synth"


def merge_settings(overrides: dict | None) -> dict:
    """DEFAULT_SETTINGS updated recursively with ``overrides`` (unknown keys raise ValueError)."""
    out = copy.deepcopy(DEFAULT_SETTINGS)

    def rec(dst: dict, src: dict, path: str) -> None:
        for k, v in src.items():
            if k not in dst:
                raise ValueError(f"unknown synth setting {path}{k!r}; known: {sorted(dst)}")
            if isinstance(dst[k], dict) and k not in ("exaggeration",):
                if not isinstance(v, dict):
                    raise ValueError(f"synth setting {path}{k} must be a mapping, got {v!r}")
                if k == "looks":
                    dst[k] = {d: dict(m) for d, m in v.items()} if set(v) >= set(DOMAINS) else {**dst[k], **v}
                else:
                    rec(dst[k], v, f"{path}{k}.")
            elif k == "exaggeration":
                dst[k] = {**dst[k], **{d: dict(m or {}) for d, m in v.items()}}
            else:
                dst[k] = list(v) if isinstance(v, tuple) else v

    rec(out, dict(overrides or {}), "")
    # resolve the exaggeration to full per-domain fields, so equal settings compare (and hash) equal
    out["exaggeration"] = {
        dom: {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(ex).items()}
        for dom, ex in exaggeration_from_dict(out["exaggeration"]).items()
    }
    _validate(out)
    return out


def experiment_settings(name: str) -> dict:
    """The world an experiment config trains on, for :func:`merge_settings` (previews and
    benchmarks of a recipe's world): the ``synthetic`` block of the data preset that
    ``conf/experiment/NAME.yaml`` picks (``override /data: PRESET``, read with the files
    ``conf/data/PRESET.yaml`` starts from) with the experiment's own ``data.synthetic`` on top,
    without the sample count, seed and worker count."""
    conf = Path(__file__).resolve().parents[1] / "conf"
    path = conf / "experiment" / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"no experiment config {path}")
    cfg = OmegaConf.load(path)
    preset = None
    for entry in cfg.get("defaults") or []:
        if OmegaConf.is_dict(entry) and "override /data" in entry:
            preset = entry["override /data"]
    node = OmegaConf.select(cfg, "data.synthetic")
    if preset is None and node is None:
        raise ValueError(f"{path} picks no data preset and sets no data.synthetic world")
    world = _preset_synthetic(conf / "data", preset) if preset is not None else OmegaConf.create({})
    out = OmegaConf.to_container(OmegaConf.merge(world, node or {}))
    for k in ("num_samples", "seed", "workers"):
        out.pop(k, None)
    return out


def _preset_synthetic(folder: Path, name: str):
    """``synthetic`` of ``folder/NAME.yaml`` after the files its defaults list (siblings, merged first)."""
    path = folder / f"{name}.yaml"
    if not path.is_file():
        raise FileNotFoundError(f"no data preset {path}")
    cfg = OmegaConf.load(path)
    parts = [_preset_synthetic(folder, e) for e in cfg.get("defaults") or [] if isinstance(e, str) and e != "_self_"]
    return OmegaConf.merge(*parts, cfg.get("synthetic") or {})


def _validate(s: dict) -> None:
    if s["contour_top"] not in CONTOUR_TOPS:
        raise ValueError(f"contour_top must be one of {CONTOUR_TOPS}, got {s['contour_top']!r}")
    if not (isinstance(s["image_size"], int) and s["image_size"] >= 16):
        raise ValueError(f"image_size must be an int >= 16, got {s['image_size']!r}")
    for k in ("test_fraction", "artist_fraction"):
        if not 0.0 <= float(s[k]) <= 1.0:
            raise ValueError(f"{k} must be in [0, 1], got {s[k]!r}")
    if s["image_format"] not in IMAGE_FORMATS:
        raise ValueError(f"image_format must be one of {IMAGE_FORMATS}, got {s['image_format']!r}")
    if not 1 <= int(s["jpeg_quality"]) <= 100 or not 0 <= int(s["png_compression"]) <= 9:
        raise ValueError(f"jpeg_quality must be 1-100 and png_compression 0-9, got {s['jpeg_quality']!r}, {s['png_compression']!r}")
    if int(s["batch_size"]) < 1 or int(s["workers"]) < 1:
        raise ValueError(f"batch_size and workers must be >= 1, got {s['batch_size']!r}, {s['workers']!r}")
    # knobs added after synth-3: (section, (lo, hi) ranges with their least lo, probabilities)
    for part, ranges, probs in (("head", (("forehead_height", 0.0), ("forehead_width", 0.0)), ("forehead",)),
                                ("body", (("neck_length", -0.5), ("shoulder_width", 0.0)), ("collar", "suit")),
                                ("accessories", (), ("glasses", "sunglasses", "hat")),
                                ("teeth", (), ("rows", "lower", "tongue")),
                                ("fringe", (("length", 0.0),), ("p", "swept"))):
        knobs = s[part]
        for k, least in ranges:
            r = knobs[k]
            if len(r) != 2 or not least <= float(r[0]) <= float(r[1]):
                raise ValueError(f"{part}.{k} must be [lo, hi] with {least} <= lo <= hi, got {r!r}")
        for k in probs:
            if not 0.0 <= float(knobs[k]) <= 1.0:
                raise ValueError(f"{part}.{k} is a probability in [0, 1], got {knobs[k]!r}")
    for dom in DOMAINS:
        mix = s["looks"].get(dom)
        if not mix or any(k not in LOOKS for k in mix) or sum(mix.values()) <= 0:
            raise ValueError(f"looks.{dom} must map some of {LOOKS} to positive weights, got {mix!r}")


def _weyl(index: int, step: float, offset: float) -> float:
    return (offset + index * step) % 1.0


def assignment(index: int, seed: int, settings: dict) -> tuple[str, str]:
    """(split, domain) of sample ``index``: "train"|"test", "artist"|"augmented".

    Two low-discrepancy (Weyl) sequences with rationally independent steps,
    offset by the seed, give each prefix of the samples the configured test
    and artist fractions closely and cross both (both domains in both splits).
    """
    off = np.random.default_rng([int(seed), 7]).uniform(size=2)
    split = "test" if _weyl(index, math.sqrt(2.0) - 1.0, off[0]) < float(settings["test_fraction"]) else "train"
    domain = "artist" if _weyl(index, (math.sqrt(5.0) - 1.0) / 2.0, off[1]) < float(settings["artist_fraction"]) else "augmented"
    return split, domain


def sample_rngs(seed: int, index: int) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """Independent (shape, pose, look) generators of one sample."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return tuple(np.random.default_rng(c) for c in ss.spawn(3))  # type: ignore[return-value]


class Sample(NamedTuple):
    """One synthetic sample.

    image (H, W, 3) uint8 RGB; landmarks (68, 2) float64 crop pixels; vertices (V, 3)
    float64 canonical frame, zero mean, template units; pose (6,) float64 (camera.py layout);
    meta: JSON-friendly dict (pose, yaw/pitch/roll degrees, domain, look, split, shape summary).
    """

    index: int
    image: np.ndarray
    landmarks: np.ndarray
    vertices: np.ndarray
    pose: np.ndarray
    meta: dict


def sample_pose(rng: np.random.Generator, vertices: np.ndarray, size: int, p: dict) -> tuple[np.ndarray, np.ndarray]:
    """A random pose that frames the face.

    Args:
        rng: the sample's pose generator.
        vertices: (V, 3) canonical mesh.
        size: image side, pixels.
        p: the ``pose`` settings.
    Returns:
        pose (6,) float64, euler (3,) yaw, pitch, roll in degrees.
    """
    def trunc(std, lim):  # truncated normal by redrawing (clipping would pile up at the limit)
        for _ in range(20):
            x = rng.normal(0.0, std)
            if abs(x) <= lim:
                return float(x)
        return float(rng.uniform(-lim, lim))

    yaw, pitch, roll = trunc(p["yaw_std"], p["max_yaw"]), trunc(p["pitch_std"], p["max_pitch"]), trunc(p["roll_std"], p["max_roll"])
    fill = rng.uniform(*p["fill"])
    jit = rng.uniform(-1, 1, 2) * float(p["jitter"])
    # camera.euler_to_matrix's convention, R = R_z(roll) R_x(pitch) R_y(yaw), in numpy
    # (a handful of small torch calls per sample cost more than the rest of this function)
    (cy, sy), (cp, sp), (cr, sr) = ((math.cos(math.radians(a)), math.sin(math.radians(a))) for a in (yaw, pitch, roll))
    R = (np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
         @ np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
         @ np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]]))
    unit = np.concatenate([[1.0], Rotation.from_matrix(R).as_rotvec(), [0.0, 0.0]])
    # the unit pose's pixels are (x, -y) of the rotated mesh; row-wise extremes are cheap
    cam = R @ vertices.T  # (3, V)
    lo = np.array([cam[0].min(), -cam[1].max()])
    hi = np.array([cam[0].max(), -cam[1].min()])
    s = fill * size / max(float((hi - lo).max()), 1e-9)
    centre = 0.5 * (lo + hi) * s
    t = np.full(2, (size - 1) / 2.0) - centre + jit * size
    # keep the face inside the image
    t = np.clip(t, -lo * s, (size - 1) - hi * s) if np.all((hi - lo) * s <= size - 1) else t
    pose = unit.copy()
    pose[0] = s
    pose[4:6] = t
    return pose, np.array([yaw, pitch, roll])


FACE_MODEL_KEYS = ("vertices", "faces", "landmarks", "contour_candidates", "id_basis", "id_std", "exp_basis", "exp_std")


def load_face_model_file(path: str | os.PathLike):
    """A FaceModel from an .npz file (for other face models and for tests).

    The file holds ``vertices`` (V,3), ``faces`` (F,3), ``landmarks`` (68,),
    ``contour_candidates`` (17,K), optionally ``mirror`` (V,), and ``id_basis`` (K1,V,3),
    ``id_std`` (K1,), ``exp_basis`` (K2,V,3), ``exp_std`` (K2,) as in :class:`cariface.assets.FaceModel`.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"face_model file {p} does not exist")
    with np.load(p, allow_pickle=False) as z:
        missing = [k for k in FACE_MODEL_KEYS if k not in z.files]
        if missing:
            raise ValueError(f"face_model file {p} lacks arrays {missing}; expected {FACE_MODEL_KEYS}")
        a = {k: z[k] for k in z.files}
    tpl = Template(
        vertices=a["vertices"].astype(np.float64), faces=a["faces"].astype(np.int64),
        landmarks=a["landmarks"].astype(np.int64), contour_candidates=a["contour_candidates"].astype(np.int64),
        mirror=a["mirror"].astype(np.int64) if "mirror" in a else None, name=p.stem,
    )
    return FaceModel(tpl, a["id_basis"].astype(np.float64), a["id_std"].astype(np.float64),
                     a["exp_basis"].astype(np.float64), a["exp_std"].astype(np.float64))


def resolve_face_model(spec):
    """The face model a ``face_model`` setting names: None -> the built-in model, a path -> that .npz."""
    if spec is None or spec == "builtin":
        return load_face_model()
    return load_face_model_file(spec)


class SynthWorld:
    """Makes samples: shapes (batched), poses, labels, renders.

    Args:
        settings: merged settings (see :func:`merge_settings`).
        seed: the dataset seed.
        face_model: a FaceModel (default: the one ``settings["face_model"]`` names).
    """

    def __init__(self, settings: dict, seed: int, face_model=None):
        self.settings = settings
        self.seed = int(seed)
        if face_model is None:
            face_model = resolve_face_model(settings.get("face_model"))
        self.fm = face_model
        self.template = face_model.template
        self.shapes = ShapeSampler(
            face_model, exaggeration_from_dict(settings["exaggeration"]), encode=settings["encode"],
            max_rotation=settings["max_rotation"], max_log_stretch=settings["max_log_stretch"],
            basis_cache=default_cache_root() if settings["basis_cache"] else None,
        )
        self.mesh = RenderMesh(self.template.vertices, self.template.faces)
        self.layout = PaintLayout(self.template, int(settings["paint_size"]))
        self.uv = self.mesh.extend(self.layout.uv.astype(np.float64))
        # the labels' convention only: shapes, paint and images follow the face model's own landmarks,
        # so a set differs from the template-convention one in points 0-2 / 14-16 alone
        self.label_template = with_contour_top(face_model, settings["contour_top"]).template
        front = settings["contour_front"]
        self.candidates = None if front is None else extend_candidates(self.label_template, float(front))
        self._mouth_patch: MouthPatchMesh | None = None  # built on the first sample with painted teeth

    def mouth_patch(self) -> MouthPatchMesh:
        """The render mesh whose mouth cap reads its own disc of the paint map (:mod:`cariface.synth.teeth`)."""
        if self._mouth_patch is None:
            self._mouth_patch = MouthPatchMesh(self.mesh, self.template.vertices, self.template.landmarks[60:68],
                                               self.uv, int(self.settings["paint_size"]))
        return self._mouth_patch

    def make(self, indices: list[int]) -> list[Sample]:
        """Samples of the given indices (decoded together, so pass one chunk at a time)."""
        rngs = [sample_rngs(self.seed, i) for i in indices]
        assign = [assignment(i, self.seed, self.settings) for i in indices]
        params = [self.shapes.sample_params(r[0], dom) for r, (_, dom) in zip(rngs, assign)]
        verts = self.shapes.decode(params)
        return [self._render(i, v, p, r, a) for i, v, p, r, a in zip(indices, verts, params, rngs, assign)]

    def _render(self, index, verts, params, rngs, assign) -> Sample:
        _, rng_pose, rng_look = rngs
        split, domain = assign
        size = int(self.settings["image_size"])
        pose, euler = sample_pose(rng_pose, verts, size, self.settings["pose"])
        R = camera.pose_rotation(torch.as_tensor(pose)).numpy()
        ext = self.mesh.extend(verts)
        normals = self.mesh.vertex_normals(ext)
        labels = landmark_labels(verts, pose, self.label_template, normals[: len(verts)],
                                 self.settings["contour_threshold"], self.candidates, R)
        mix = self.settings["looks"][domain]
        names = sorted(mix)
        w = np.array([float(mix[n]) for n in names])
        look_name = names[int(rng_look.choice(len(names), p=w / w.sum()))]
        look = sample_look(rng_look, look_name)
        paint = paint_map(self.layout, look, rng_look)
        shading = sample_shading(rng_look, look_name)
        pix, depth, _ = camera.project_points(ext, pose, R)
        bg = background(rng_look, (size, size), look_name)
        head_extras(bg, rng_look, verts, pose, look, look_name, R, self.settings["head"], self.settings["body"])
        mesh, uv, cam_normals = self.mesh, self.uv, normals @ R.T
        teeth = None
        knobs = self.settings["teeth"]
        if float(knobs["rows"]) > 0:
            # a stream of its own: with the knob on, the rest of the picture is the picture without it
            rng_teeth = np.random.default_rng([self.seed, int(index), 0x7EE7])
            if rng_teeth.uniform() < float(knobs["rows"]):
                mesh = self.mouth_patch()
                teeth = paint_teeth(paint, mesh, rng_teeth, knobs)
                uv = mesh.uv
                pix, depth, cam_normals = (mesh.with_rim(a) for a in (pix, depth, cam_normals))
        color, aux = get_renderer().draw(mesh, pix, depth, cam_normals, uv, paint, shading, (size, size),
                                         aux=look_name != "photo")
        image = finish(color, aux, bg, look, rng_look)
        fringe = self.settings["fringe"]
        has_fringe = False
        if float(fringe["p"]) > 0 and look.has_hair:
            rng_fringe = np.random.default_rng([self.seed, int(index), FRINGE_STREAM])
            if rng_fringe.uniform() < float(fringe["p"]):
                draw_fringe(image, rng_fringe, verts, self.template.landmarks, pose, R, look.hair,
                            look_name == "ink", fringe)
                has_fringe = True
        worn = draw_accessories(image, rng_look, verts, self.template.landmarks, pose, R, look_name,
                                self.settings["accessories"])
        meta = {
            "index": int(index),
            "split": split,
            "domain": domain,
            "look": look_name,
            "pose": [float(x) for x in pose],
            "yaw": float(euler[0]), "pitch": float(euler[1]), "roll": float(euler[2]),
            "image_size": [size, size],
            "silhouette_contour": [int(j) for j in np.nonzero(labels.silhouette)[0]],
            "shape": params.summary(),
            "style": look.meta(),
            "seed": self.seed,
            "generator": GENERATOR_VERSION,
        }
        if worn:  # only sets made with the accessories on carry the key
            meta["accessories"] = worn
        if teeth is not None:  # likewise the teeth
            meta["teeth"] = teeth
        if has_fringe:  # and the fringe
            meta["fringe"] = True
        return Sample(int(index), image, labels.landmarks.astype(np.float64), verts.astype(np.float64), pose, meta)
