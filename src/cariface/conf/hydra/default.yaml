# Run folders never collide (microseconds); a multirun writes summary.md / summary.csv in its sweep folder.
run:
  dir: ${paths.log_dir}/${task_name}/runs/${now:%Y-%m-%d_%H-%M-%S-%f}
sweep:
  dir: ${paths.log_dir}/multiruns/${now:%Y-%m-%d_%H-%M-%S-%f}
  subdir: ${hydra.job.num}
job:
  chdir: false
callbacks:
  sweep_summary:
    _target_: cariface.callbacks.sweep_summary.SweepSummary
    prefix: test/
