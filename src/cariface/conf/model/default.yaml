# The paper's network (cariface.model.module.CariFaceModule). docs/training.md
_target_: cariface.model.module.CariFaceModule
template: ${template}
image_size: ${data.image_size}
encoder:
  arch: resnet34           # resnet18 | resnet34 | resnet50
  weights: null            # null: random init; imagenet: torchvision weights, only from the local torch cache
  lr_scale: 1.0            # the backbone's learning rate / the optimiser's (its final head, the decoder and the
                           # other heads keep the full rate); < 1 keeps pretrained features closer to ImageNet
shape_dim: 210
decoder_hidden: [300, 500] # the last size is the PCA basis size
pca_init: true             # last decoder layer = DR PCA of the training meshes (components * sqrt(variance))
pca:                       # settings of that PCA (cariface.space.pca.load_or_build_pca; cached by data + settings)
  num_components: 500      # the decoder pads with small random columns when the data gives fewer
  max_meshes: 1000         # at most this many training meshes (evenly spread) enter the PCA
  source: encoded          # encoded: DR of each mesh | fitted: DR of its Eq. 5 fit (the paper)
  cache_dir: null          # null: DATASET/cache, or $CARIFACE_CACHE/pca for in-memory meshes
  start: random            # random: the layers before the basis start random, scaled down | linear: they pass the
                           # code to the first shape_dim coefficients, so the decoder starts as DR-PCA's map
silhouette_update: true   # re-choose the 17 contour vertices at every step: in training as train_contour says, else as eval_contour
eval_contour: visibility   # validation/test/evaluate/Predictor, no labels: visibility (label-free rule) | fixed (template ids)
train_contour: label       # the contour vertices E_lan trains: label (the paper's update) | eval (eval_contour's
                           # label-free rule: the vertices the test scores) | both (the mean of the two terms)
decoder_lr_scale: 1.0      # the decoder's last (PCA-initialised) layer's learning rate / the optimiser's
lambda_ver: 1.0            # the one place the loss weights are set; callbacks/lambda_schedule reads them
lambda_lan: 1.0e-5         # (before its switch_step; lambda_lan_end after it)
loss_reduction: sum        # sum over points then mean over the batch (paper balance) | mean
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-4
lr_schedule:               # cariface.model.lr_schedule; the paper: a constant rate
  kind: constant           # constant | cosine (1 -> final_ratio x lr at trainer.max_steps) | wsd (constant, then
  warmup_steps: 0          # linear from decay_from x max_steps to final_ratio); a linear warm-up over this many steps first
  final_ratio: 0.05
  decay_from: 0.8
solver_backend: auto        # auto (sparse on CPU, dense on CUDA) | sparse (block Cholesky) | cholmod | dense
box_fill: 0.8333333333     # landmark box / crop side at pose zero (the data crop uses 1/1.2)
test_keep_images: 16
eval_flip: false           # label-free landmarks averaged with the mirrored crop's (test-time flip; inference only)
predict_refine:            # what the recipe recommends to the Predictor (stored in the checkpoint; predict's
  passes: 0                # refine_passes / refine_context override it): re-crops from the predicted landmarks,
  context: null            # and the kept square / their box in those passes (null: no mask). docs/predict.md
  tol: null                # stop an image's refinement once its crop moves by less than this (null: all passes)
predict_mesh_fit: {}       # the mesh consistency step's settings the recipe recommends to the Predictor (stored in
                           # the checkpoint; {}: cariface.fit.mesh_fit.MESH_FIT_DEFAULTS), e.g. {regulariser: 100.0}
landmark_head:             # 2D heat-map head on the encoder's stride-8/16 maps (cariface.model.landmark_head;
  enabled: false           # a sim-to-real switch, not the paper's): soft-argmax landmarks trained on the 2D labels
  weight: 1.0              # of its loss (mean distance / crop side) beside E_ver and E_lan
  points: inner            # inner: it gives points 17-67, the mesh the contour | all: all 68
  width: 64
