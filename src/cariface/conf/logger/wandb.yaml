# Offline by default: files in <run dir>/wandb, upload later with `wandb sync <run dir>/wandb/offline-run-*`.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  save_dir: ${paths.output_dir}
  offline: true
  project: cariface
  name: ${task_name}
  log_model: false
  group: ""
  tags: []
