# @package _global_
# Table 2, row "DAN": the Deep Alignment Network (Kowalski et al. 2017) on the same crops and data:
# stage 1 regresses the 68 points from the crop resized to 112 px; stage 2 sees the crop warped so
# the estimate goes onto the mean shape, its heat map and stage 1's feature image, and corrects it.
# Both stages trained together on their landmark losses; no mesh (cariface.model.baselines.dan).
# pca_init sets the mean shape from the training landmarks. docs/training.md
defaults:
  - paper
  - _self_

task_name: table2_dan
model:
  _target_: cariface.model.baselines.regressor_modules.DANModule
  encoder:
    arch: dan
    stages: 2
    input_size: 112
    width: 64
    dropout: 0.5
    heat_radius: 8.0
  pca_init: true
  silhouette_update: false
