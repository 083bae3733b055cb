# @package _global_
# The README's main job on a 2-core CPU machine in 12-24 minutes by the machine, from nothing (729 s
# measured on the fastest, docs/sim2real.md): generates 3,000 synthetic caricatures at 128 px with the
# `transfer` recipe's world (caricature proportions, the real annotators' contour-top convention, necks
# and clothes, fringes),
# trains an EfficientNet-Lite0 (ImageNet) version of the network with the 2D landmark head for
# 800 steps (batch 16, the rate decaying over the last fifth), tests the checkpoint best on
# validation (the paper tests its last one; docs/training.md) and prints the test figures beside
# the mean-shape baseline.  python -m cariface.train +experiment=demo
# Real dev set (NME iod, crops 1.0 / 1.2 / 1.4): 13.9 / 16.0 / 20.4 % in one pass, 14.5 / 14.7 / 16.7 %
# the way the Predictor runs it (one masked refinement pass, model.predict_refine).
# Choices (and the paper's values) in docs/training.md.
defaults:
  - override /data: synthetic
  - override /logger: csv

task_name: demo
test_ckpt: best            # selection on the validation split (label-free scoring), documented in docs/training.md
data:
  synthetic:
    num_samples: 3000
    seed: 0
    image_size: 128
    workers: 2
    contour_top: eye_corner  # as in `transfer` (cariface.assets.conventions)
    exaggeration:            # caricature proportions, as in `transfer` (cariface.synth.shapes.PROPORTION_WARPS)
      artist: {proportions: 0.8}
      augmented: {proportions: 0.5, proportion_scale: 0.5}
    body:                  # short necks and clothes, as in `transfer` (docs/sim2real.md: 19.0 -> 18.6 % at crop 1.2)
      neck_length: [-0.15, 0.3]
      shoulder_width: [1.0, 1.8]
      collar: 0.5
      suit: 0.4
    fringe:                # fringes, as in `transfer` (docs/sim2real.md): on one VM seeds 0 / 1 / 2 scored 14.59 /
      p: 0.5               # 14.69 / 14.33 % at crop 1.2 the recommended way, against 14.80 / 14.94 / 16.47 without
  image_size: 128
  batch_size: 16
  num_workers: 1
  # sim-to-real recipe (docs/sim2real.md): the crop's scale and centre vary, so the
  # network reads the face instead of the crop; art filters re-draw the crops
  crop_jitter: 0.08
  crop_scale_jitter: 0.2   # crop side 1.2 x (1 +- 0.2) of the landmark box
  augment:
    style_p: 0.3
    rotate: 10.0
    context_p: 0.3         # context masks, for the masked refinement pass (cariface.data.context)
model:
  encoder:                 # ImageNet-pretrained EfficientNet-Lite0 (weights fetched and verified on first use;
    arch: efficientnet_lite0   # cariface.assets.backbone); it transferred better than ResNet-18 from scratch
    weights: imagenet      # (docs/sim2real.md)
  landmark_head:           # soft-argmax heat maps for the inner points (cariface.model.landmark_head): on the
    enabled: true          # dev set 23.2 -> 19.5 % at crop 1.2 at the demo budget (docs/sim2real.md)
    weight: 1000.0         # its loss (crop sides) brought level with E_ver (about 80 at the start)
  eval_flip: true          # test-time flip: a further 1.1 points on the dev set
  predict_refine:          # what predict does by default with this checkpoint: one refinement pass that
    passes: 1              # shows only the predicted landmark box (1.0 x; the setting measured on `transfer`
    context: 1.0           # before this recipe existed): 15.9 -> 14.8 % at crop 1.2
  pca:
    max_meshes: 500
  optimizer:
    lr: 3.0e-4
  lr_schedule:             # constant, then linear to 5 % over the last fifth (cariface.model.lr_schedule)
    kind: wsd
    decay_from: 0.8
    final_ratio: 0.05
trainer:
  accelerator: cpu
  max_steps: 800
  val_check_interval: 200
  log_every_n_steps: 10
callbacks:
  lambda_schedule:
    switch_step: 400       # half-way, as the paper's 1K of 2K
  last_checkpoint:
    every_n_train_steps: 50
