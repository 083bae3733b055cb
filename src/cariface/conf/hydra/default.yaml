# Run folders never collide (microseconds); a multirun writes summary.md / summary.csv in its sweep folder.
# A sweep continues where it stopped when its command runs again with the same folder
# (name it: hydra.sweep.dir=outputs/multiruns/NAME, or pass the timestamped one): the jobs keep
# their folders by job number, finished ones are skipped, the others resume (docs/training.md).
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
