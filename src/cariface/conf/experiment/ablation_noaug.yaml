# @package _global_
# Paper ablation: the full method with data.use_augmented=false.
# python -m cariface.train +experiment=ablation_noaug ; all three: -m '+experiment=glob(ablation_*)'
defaults:
  - paper
  - _self_

task_name: ablation_noaug
data:
  use_augmented: false
