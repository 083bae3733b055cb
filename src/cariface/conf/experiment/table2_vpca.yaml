# @package _global_
# Table 2, row "V-PCA": a fixed PCA of the training meshes in vertex coordinates (210 components);
# the network regresses its coefficients and the pose; same projection and silhouette update;
# pca_init builds the vertex basis from the training meshes. docs/training.md
defaults:
  - paper
  - _self_

task_name: table2_vpca
model:
  _target_: cariface.model.baselines.modules.VertexPCAModule
  shape_dim: 210
  pca_init: true
