# @package _global_
# Table 2, row "VCNN": the vanilla CNN of Wu et al. 2017 on the same crops and data: the crop
# resized to 40 px, four convolutions with max pooling, FC 100, FC 136 regressing the points
# directly; normalised squared landmark loss only, no mesh (cariface.model.baselines.vcnn).
# pca_init sets the mean shape from the training landmarks. docs/training.md
defaults:
  - paper
  - _self_

task_name: table2_vcnn
model:
  _target_: cariface.model.baselines.regressor_modules.VCNNModule
  encoder:
    arch: vcnn
    input_size: 40
  pca_init: true
  silhouette_update: false
