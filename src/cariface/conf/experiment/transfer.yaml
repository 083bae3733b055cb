# @package _global_
# The synthetic-only recipe for real caricatures at a 2-hour budget on a 2-core CPU: demo's world
# (data=sim2real) and network at 12,000 samples and 6,500 steps, the landmark head's own contour,
# context masks on half the crops; recommended to the Predictor: refinement passes until the crop
# settles, and a mesh consistency step with a weaker prior and more shape directions than the
# default (chosen on this recipe's synthetic validation split, docs/predict.md). The real dev
# set is logged as real/* at every validation (callbacks.real_transfer).
#   python -m cariface.train +experiment=transfer      Figures and the runs behind each setting: docs/sim2real.md
defaults:
  - override /data: sim2real
  - override /logger: csv

task_name: transfer
data:
  synthetic:
    num_samples: 12000
  batch_size: 16
  num_workers: 1
  augment:
    context_p: 0.5
    context_keep: [0.9, 1.3]
model:
  encoder:
    arch: efficientnet_lite0
    weights: imagenet
  landmark_head:
    enabled: true
    weight: 1000.0
    points: all
  eval_flip: true
  predict_refine:
    passes: 6
    context: 1.0
    tol: 0.01
  predict_mesh_fit:
    regulariser: 30.0
    directions: 160
  pca:
    max_meshes: 1000
  optimizer:
    lr: 3.0e-4
  lr_schedule:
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
