# @package _global_
# Jobs of a multirun run one after another in this process.
defaults:
  - override /hydra/launcher: basic
