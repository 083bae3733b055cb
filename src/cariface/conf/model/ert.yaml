# dlib's ERT shape predictor as a Table 2 method (cariface.model.baselines.ert.ERTModule): trained on the
# training crops when fitting starts, cached by content, tested through the same TestReport. docs/training.md
_target_: cariface.model.baselines.ert.ERTModule
template: ${template}
image_size: ${data.image_size}
options:                   # ERTBaseline.train options (cariface.model.baselines.ert_predictor; dlib's defaults but threads)
  cascade_depth: 10
  tree_depth: 4
  num_trees_per_cascade_level: 500
  nu: 0.1
  oversampling_amount: 20
  feature_pool_size: 400
  num_test_splits: 20
  num_threads: 2
  pad: 0.1
  upsample: 1
max_train: null            # at most this many training crops (evenly spread); null: all
cache_dir: null            # null: $CARIFACE_CACHE/ert
test_keep_images: 16
lambda_ver: 1.0            # read by callbacks/lambda_schedule (shared with the network rows); unused by ERT
lambda_lan: 1.0e-5
