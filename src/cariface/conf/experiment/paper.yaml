# @package _global_
# The full method of the paper: ResNet-34 at 224, PCA-initialised decoder, silhouette
# update, Adam lr 1e-4, batch 32, 2K steps, lambda_lan 100x larger from step 1K. The lambdas are the
# paper's schedule (1e-5 -> 1e-3) rebalanced 30x for our units: with the literal values the pose
# barely learns (docs/training.md, "Why the paper's path trailed the 2D rows"). E_lan trains the
# contour vertices the label-free test rule picks (model.train_contour: eval), not the label-chosen
# ones of the paper's update, so the loss sees the points the test scores (same section).
# As in the paper: the PCA is built from Eq. 5-fitted DRs (cached) and the model
# tested is the last one (a fixed 2K steps), not one chosen on validation.
# python -m cariface.train +experiment=paper
defaults:
  - override /data: synthetic
  - override /model: default
  - override /trainer: default

task_name: paper
test_ckpt: last
data:
  use_augmented: true
  batch_size: 32
  image_size: 224
model:
  encoder:
    arch: resnet34
  pca_init: true
  pca:
    source: fitted
  silhouette_update: true
  train_contour: eval
  lambda_lan: 3.0e-4
  optimizer:
    lr: 1.0e-4
trainer:
  max_steps: 2000
  precision: 32-true
callbacks:
  lambda_schedule:
    lambda_lan_end: 3.0e-2
    switch_step: 1000
