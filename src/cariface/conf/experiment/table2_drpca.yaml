# @package _global_
# Table 2, row "DR-PCA": the decoder replaced by a fixed linear map onto the first 210 DR PCA
# components of the training meshes (pca_init builds the map; without it the map stays at the
# identity DR), then the mesh solve (cariface.model.baselines). docs/training.md
defaults:
  - paper
  - _self_

task_name: table2_drpca
model:
  _target_: cariface.model.baselines.modules.FixedDRPCAModule
  shape_dim: 210
  pca_init: true
