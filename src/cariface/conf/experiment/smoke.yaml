# @package _global_
# Seconds-long end-to-end run for tests and CI: 16 synthetic samples at 64 px,
# ResNet-18, batch 4, 4 steps, no logger, no real set.  python -m cariface.train +experiment=smoke
defaults:
  - override /data: synthetic
  - override /logger: none

task_name: smoke
data:
  synthetic:
    num_samples: 16
    seed: 0
    image_size: 64
  image_size: 64
  batch_size: 4
  num_workers: 0
model:
  encoder:
    arch: resnet18
  pca:
    max_meshes: 16
  test_keep_images: 4
trainer:
  accelerator: cpu
  max_steps: 4
  val_check_interval: 2
  log_every_n_steps: 1
  enable_progress_bar: false
callbacks:
  lambda_schedule:
    switch_step: 2
  test_report:
    grid_images: 4
  real_transfer:
    folder: null
