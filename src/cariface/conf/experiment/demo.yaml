# @package _global_
# The README's main job (make demo) on a 2-core CPU from nothing: the sim-to-real world (data=sim2real)
# at 3,000 samples, an ImageNet EfficientNet-Lite0 version of the network with the 2D landmark head
# and the test-time flip, 800 steps of 16, tested on its best validation checkpoint beside the
# mean-shape baseline.  python -m cariface.train +experiment=demo
# Why each setting differs from the paper: docs/training.md ("The demo"); its figures: docs/sim2real.md.
defaults:
  - override /data: sim2real
  - override /logger: csv

task_name: demo
test_ckpt: best
data:
  synthetic:
    num_samples: 3000
  batch_size: 16
  num_workers: 1
  augment:
    context_p: 0.3
model:
  encoder:
    arch: efficientnet_lite0
    weights: imagenet
  landmark_head:
    enabled: true
    weight: 1000.0
  eval_flip: true
  predict_refine:
    passes: 1
    context: 1.0
  pca:
    max_meshes: 500
  optimizer:
    lr: 3.0e-4
  lr_schedule:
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
    switch_step: 400
  last_checkpoint:
    every_n_train_steps: 50
