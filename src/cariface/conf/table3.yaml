# python -m cariface.fit.table3 root=DIR [num=40] [split=test] [network=RUN_DIR] [out=table3.md]
# Table 3 of the paper on data whose true meshes are known (cariface.fit.table3, docs/fitting.md).
defaults:
  - _self_
  - override hydra/hydra_logging: none
  - override hydra/job_logging: none

root: ???                  # release-layout folder with vertex files (e.g. a cariface.synth set)
num: 40                    # images fitted, evenly spread over the split
split: test                # which list of data to read
models: [linear_id, linear_id_exp, dr]   # rows, in order (cariface.fit.dataset.MODELS; dr_pca too)
batch_size: 8              # images fitted together
max_iter: 20               # Levenberg-Marquardt iterations at most per fit
network: null              # a training run folder whose metrics.json gives the network's row
out: null                  # also write the markdown table to this file

hydra:
  run:
    dir: .                 # write nothing of Hydra's own into the cwd
  output_subdir: null
  job:
    chdir: false
