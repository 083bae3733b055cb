# @package _global_
# Paper ablation: the full method with model.silhouette_update=false.
# python -m cariface.train +experiment=ablation_nosil ; all three: -m '+experiment=glob(ablation_*)'
defaults:
  - paper
  - _self_

task_name: ablation_nosil
model:
  silhouette_update: false
