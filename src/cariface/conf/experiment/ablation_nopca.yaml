# @package _global_
# Paper ablation: the full method with model.pca_init=false.
# python -m cariface.train +experiment=ablation_nopca ; all three: -m '+experiment=glob(ablation_*)'
defaults:
  - paper
  - _self_

task_name: ablation_nopca
model:
  pca_init: false
