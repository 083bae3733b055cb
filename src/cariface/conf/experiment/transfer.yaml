# @package _global_
# Best synthetic-only recipe for real caricatures on a 2-core CPU machine (budget 2 hours,
# data generation included; 82 minutes measured on the fastest 2-core VM, 119 on another, about
# 3 hours estimated on one that trains at 0.64 steps per second; real dev set 9.6 / 9.5 % NME
# iod at crop 1.2 over seeds 0 / 1 the way predict runs the checkpoint, 10.0 / 10.5 % in one pass:
# docs/sim2real.md): the synth-3 world with caricature proportions, clothes and fringes, 12,000 samples
# at 128 px with the real annotators' contour-top convention, an ImageNet-pretrained EfficientNet-Lite0 version of the paper's network with the
# 2D landmark head and the test-time flip, 6,500 steps of 16 at a constant rate that decays
# linearly over the last fifth, crops whose scale and centre vary, art-filter re-drawings, context masks; the
# real dev set is logged as real/* at every validation (callbacks.real_transfer).
#   python -m cariface.train +experiment=transfer
defaults:
  - override /data: synthetic
  - override /logger: csv

task_name: transfer
data:
  synthetic:
    num_samples: 12000
    seed: 0
    image_size: 128
    workers: 2
    contour_top: eye_corner  # labels of contour points 0-2 / 14-16 where real annotators put them
                             # (cariface.assets.conventions): 11.6 -> 11.4 % at crop 1.2, 15.8 -> 14.8 % at 1.4
    exaggeration:          # caricature proportions (cariface.synth.shapes.PROPORTION_WARPS): wide noses and
      artist: {proportions: 0.8}     # mouths, big eyes, long lower faces and chins: 11.4 -> 10.9 % at crop 1.2
      augmented: {proportions: 0.5, proportion_scale: 0.5}
    body:                  # short necks, dressed shoulders, shirt collars and dark suits (cariface.synth.looks:
      neck_length: [-0.15, 0.3]   # the clothes' edge right under the chin, as on real caricatures): 10.9 -> 10.9 %
      shoulder_width: [1.0, 1.8]  # at crop 1.2, 14.7 -> 14.2 % at 1.4 (docs/sim2real.md)
      collar: 0.5
      suit: 0.4
    fringe:                # hair over the forehead on half the heads with hair (cariface.synth.fringe): two
      p: 0.5               # same-machine seed pairs, 9.60 / 9.49 % at crop 1.2 against 9.92 / 9.66 without
  image_size: 128
  batch_size: 16
  num_workers: 1
  crop_jitter: 0.08
  crop_scale_jitter: 0.2
  augment:
    style_p: 0.3
    rotate: 10.0
    context_p: 0.5         # half the crops painted flat outside a square about the face (cariface.data.context),
    context_keep: [0.9, 1.3]   # squares down to 0.9 x the box, as the refinement pass's mask about a too-small
                           # first prediction. At 5,000 steps with one masked refinement pass, crops 1.0 / 1.2 /
                           # 1.4: 9.3 / 10.0 / 11.8 % (at p 0.3 and [1.0, 1.3]: 9.6 / 10.2 / 11.5; docs/sim2real.md)
model:
  encoder:                 # ImageNet-pretrained EfficientNet-Lite0 (weights fetched and verified on first use;
    arch: efficientnet_lite0   # cariface.assets.backbone); it transferred better than ResNet-18 from scratch
    weights: imagenet      # (docs/sim2real.md)
  landmark_head:           # soft-argmax heat maps for the inner points (cariface.model.landmark_head): on the
    enabled: true          # dev set 23.2 -> 19.5 % at crop 1.2 at the demo budget (docs/sim2real.md)
    weight: 1000.0         # its loss (crop sides) brought level with E_ver (about 80 at the start)
    points: all            # after 3,000 steps the head's contour beat the mesh's rule on the dev set
                           # (13.1 against 13.8 % at crop 1.2; at the demo's 400 steps it is the other way round)
  eval_flip: true          # test-time flip: a further 1.1 points on the dev set
  predict_refine:          # what predict does by default with this checkpoint (and real_test/refined/* after
    passes: 6              # testing): refinement passes that show only the predicted landmark box (1.0 x;
    context: 1.0           # without the mask a refinement pass makes it worse, docs/predict.md), until the
    tol: 0.01              # crop moves by less than 1 % of its side (at most 6). Chosen from how far the crops
                           # move pass to pass on the dev pictures, no label used (docs/sim2real.md, "Refining
                           # until the crop settles"); the 6,500-step model: 9.2 / 9.5 / 10.1 % at crops
                           # 1.0 / 1.2 / 1.4 (two passes, the earlier rule: 9.0 / 9.4 / 10.3)
  pca:
    max_meshes: 1000
  optimizer:
    lr: 3.0e-4
  lr_schedule:             # constant, then linear to 5 % over the last fifth (cariface.model.lr_schedule)
    kind: wsd
    decay_from: 0.8
    final_ratio: 0.05
trainer:
  accelerator: cpu
  max_steps: 6500
  val_check_interval: 500
  log_every_n_steps: 25
callbacks:
  lambda_schedule:
    switch_step: 3250
  last_checkpoint:
    every_n_train_steps: 500
