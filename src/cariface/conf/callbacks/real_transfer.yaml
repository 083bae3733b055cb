# Real landmark-only caricatures scored at every validation, logged as real/* (never monitored). docs/sim2real.md
# A relative folder is found from the current directory or else from the repository's root.
real_transfer:
  _target_: cariface.callbacks.real_transfer.RealTransfer
  folder: ${oc.env:CARIFACE_REAL_DEV,../shared/reference/caricature_data_dev}   # absent: off
  crop_scale: 1.2          # Predictor's crop of a ground-truth box
  test_scales: [1.0, 1.2, 1.4]   # after testing: the crop-scale sweep (real_test/s<scale>/...)
  max_images: null
  mesh_reference: auto     # reference meshes for real/mesh_*: auto (FOLDER/alive if present), a folder, or null (off). docs/metrics.md
