# The paper's schedule: 2K optimiser steps, float32. Validation every val_check_interval steps.
_target_: lightning.pytorch.Trainer
default_root_dir: ${paths.output_dir}
accelerator: auto
devices: 1
precision: 32-true
fast_dev_run: false
max_steps: 2000
max_epochs: -1
val_check_interval: 200
check_val_every_n_epoch: null   # count validation intervals in steps across epochs
log_every_n_steps: 10
num_sanity_val_steps: 0
gradient_clip_val: null
deterministic: false
enable_progress_bar: true
enable_model_summary: true
