# @package _global_
# Table 2, row "L-PCA": a PCA of the box-normalised training landmarks (at most 135 = 2*68-1
# components; 210 asked, the rest stay zero; pca_init builds the basis from the training landmarks)
# plus a 2D similarity; no mesh, no contour to update, landmark loss only. docs/training.md
defaults:
  - paper
  - _self_

task_name: table2_lpca
model:
  _target_: cariface.model.baselines.modules.LandmarkPCAModule
  shape_dim: 210
  pca_init: true
  silhouette_update: false
