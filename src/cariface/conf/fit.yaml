# python -m cariface.fit data.root=DIR out=OUT [shape=dr|dr_pca|linear_id|linear_id_exp] (cariface.fit, docs/fitting.md)
# Reads the landmark-only Caricature-Data layout, writes the release layout that data=release trains on.
defaults:
  - data: caricature_data
  - _self_

template: bfm
out: ???                   # output folder (rerun the same command to resume)
shape: dr                  # dr: Eq. 4 over the built-in reference set | dr_pca: its 40-component DR PCA | linear_id (3DMM-like) | linear_id_exp (FaceWarehouse-like)
batch_size: 8              # images fitted together
progress: true
fit:                       # cariface.fit.solver.fit_landmarks options
  regulariser: null        # null: DEFAULT_REGULARISER of the model (docs/fitting.md)
  silhouette: true
  max_iter: 10             # Levenberg-Marquardt iterations at most (speed against accuracy: docs/fitting.md)
  rtol: 1.0e-6
reference: null            # builtin_reference_set options for model=dr (null: n = 100 at +-3 sd)
data:
  template: ${template}

hydra:
  run:
    dir: ${out}
  output_subdir: .fit_hydra
  job:
    chdir: false
