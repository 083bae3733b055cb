# metrics.json, the per-image CSV, the CED plot and the image grid after testing.
test_report:
  _target_: cariface.callbacks.test_report.TestReport
  output_dir: ${paths.output_dir}
  auc_threshold: ${metrics.auc_threshold}
  failure_threshold: ${metrics.failure_threshold}
  ced_threshold: ${metrics.ced_threshold}
  grid_images: 16
  mesh_reference: auto     # reference meshes for test/mesh_*: auto (DATA_ROOT/alive if present), a folder, or null (off)
