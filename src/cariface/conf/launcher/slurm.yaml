# @package _global_
# Each multirun job becomes a SLURM job (hydra-submitit-launcher; pip install cariface[slurm]).
# Fill in partition/account for your cluster, e.g. in conf/local/default.yaml.
defaults:
  - override /hydra/launcher: submitit_slurm
hydra:
  launcher:
    timeout_min: 240
    nodes: 1
    # Lightning's DDP under SLURM runs one task per GPU: both follow trainer.devices
    # (1 for trainer=gpu, 2 for trainer=ddp). python -m cariface.slurm_preview shows the script.
    tasks_per_node: ${trainer.devices}
    gpus_per_node: ${trainer.devices}
    cpus_per_task: 8
    mem_gb: 32
    partition: null
    account: null
    array_parallelism: 16
    # a job that reaches timeout_min is requeued (up to this many times) and, as a pre-empted one,
    # reruns in its folder: it resumes from its last.ckpt (finished jobs are skipped)
    max_num_timeout: 5
    submitit_folder: ${hydra.sweep.dir}/.submitit/%j
