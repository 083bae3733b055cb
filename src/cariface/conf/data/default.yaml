# Settings shared by the three data sources (cariface.data.CariDataModule); each source file
# (synthetic, release, caricature_data) starts from these and sets only what differs. docs/data.md
_target_: cariface.data.CariDataModule
source: ???                # synthetic | release | caricature_data
root: null
synthetic: {}
cache_root: null
template: dataset
use_augmented: true        # false: drop training samples with domain "augmented" (paper ablation 1)
augmented_list: null       # file naming the augmented training samples (path or stem per line); needed by use_augmented=false on release / caricature_data
batch_size: 32
eval_batch_size: null      # null: batch_size
num_workers: 2
image_size: 224
crop_scale: 1.2            # crop side / larger side of the landmark bounding box
crop_jitter: 0.05          # training crop centre jitter, fraction of the side
crop_scale_jitter: 0.0
crop_mode: landmarks       # landmarks | full (whole image, for pre-cropped sets)
border: replicate          # replicate | constant | reflect
flip_prob: 0.5
augment:
  enabled: true
  affine_p: 0.8
  rotate: 5.0              # degrees
  scale: 0.05
  translate: 0.03
  color_p: 0.5
  brightness: 0.2
  contrast: 0.2
  saturation: 0.2
  hue: 0.02
  gray_p: 0.05
  blur_p: 0.1
  blur_sigma: [0.3, 1.5]
  jpeg_p: 0.2
  jpeg_quality: [40, 95]
  style_p: 0.0             # OpenCV art re-drawing (stylize, pencil, smooth, quantise, ink; cariface.data.styles)
  styles: []               # empty: all
  border: replicate
  context_p: 0.0           # paint outside a square about the landmarks flat, as a masked refinement pass sees
  context_keep: [1.0, 1.3] # it (cariface.data.context): probability, square / landmark box, centre jitter
  context_shift: 0.05      # (fraction of the square's side)
  erase_p: 0.0             # occluders: flat rectangles of a random colour (albumentations' CoarseDropout),
  erase_holes: [1, 3]      # how many, and their sides as fractions of the crop; the labels stay
  erase_size: [0.08, 0.25]
on_bad_sample: error       # error | skip
val_fraction: 0.05         # validation carved from train by a hash of the sample name
test_fraction: 0.2         # (caricature_data only)
test_list: null            # (caricature_data only)
pin_memory: false
