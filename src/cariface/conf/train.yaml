# python -m cariface.train [+experiment=NAME] [group=option ...] [key=value ...]
# Groups: data model trainer logger callbacks paths hydra launcher debug (+experiment).
defaults:
  - data: synthetic
  - model: default
  - trainer: default
  - logger: wandb
  - callbacks: default
  - paths: default
  - hydra: default
  - launcher: local
  - _self_
  - optional local: default   # conf/local/default.yaml (gitignored): machine-specific settings
  - debug: null               # debug=default|fdr: short CPU runs for debugging (conf/debug/)

task_name: train
seed: 0
template: bfm              # shared by data and model: "bfm", a CaricatureFace folder, a mean_face.obj path
ckpt_path: null            # resume training from this checkpoint
resume: null               # auto: resume from <run dir>/checkpoints/last.ckpt when it exists, skip a finished job; null: auto in a multirun
train: true
test: true                 # after training, test the test_ckpt checkpoint
test_ckpt: best            # best (chosen on val/nme_iod; demo) | last (the paper's fixed-length protocol)
metrics:                   # thresholds for AUC / failure rate (null: cariface.eval defaults)
  auc_threshold: null
  failure_threshold: null
  ced_threshold: null      # CED x-axis end; null: 0.1 or wider to fit 90 % of the images

data:
  template: ${template}
