# @package _global_
# The full method of the paper: ResNet-34 at 224, PCA-initialised decoder, silhouette
# update, Adam lr 1e-4, batch 32, 2K steps, lambda_lan 1e-5 (model.lambda_lan) -> 1e-3 at step 1K.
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
  optimizer:
    lr: 1.0e-4
trainer:
  max_steps: 2000
  precision: 32-true
callbacks:
  lambda_schedule:
    lambda_lan_end: 1.0e-3
    switch_step: 1000
