# python -m cariface.predict ckpt_path=CKPT input=IMAGE_OR_FOLDER out=DIR
# Per image: NAME.txt (68 lines x y, image px), NAME.obj (mesh posed in image px), NAME_canonical.obj,
# NAME.json (pose, face box and how it was found, crop, checkpoint, version), NAME_overlay.jpg;
# out/summary.json lists done / skipped (with reasons) / faces not found. docs/predict.md
ckpt_path: ???
input: ???                 # an image file or a folder of images (jpg, png, webp, bmp, tif)
out: ???                   # output folder
detector: accurate         # accurate (BlazeFace, then the CNN, then HOG; without the CNN weights: HOG, HOG retry) |
                           # auto (BlazeFace, HOG, HOG retry, CNN if installed) | blazeface | dlib_hog |
                           # dlib_mmod | opencv_haar | none (whole image); docs/predict.md
refine_passes: null        # re-crops from the predicted landmarks after the first pass (null: the checkpoint's
                           # model.predict_refine, 0 for checkpoints without one; docs/predict.md)
refine_context: checkpoint # in refinement passes, paint outside this x the predicted landmark box flat (e.g. 1.0,
                           # for models trained with data.augment.context_p > 0; null: no mask; cariface.data.context)
refine_tol: checkpoint     # stop refining an image once its crop moves by less than this (e.g. 0.01 = 1 % of the
                           # crop side; refine_passes is then the most; null: every pass runs)
mesh_fit: fit              # fit: the mesh and pose fitted to the landmarks, which are then its projections (the
                           # .txt and the .obj agree) | network: the network's own mesh; docs/predict.md
box: null                  # [x_min, y_min, x_max, y_max] px: your own face box (single image input)
landmarks: null            # a 68-line "x y" file to crop around (single image input)
redo: false                # predict again images whose NAME.json exists
overlay: true              # write NAME_overlay.jpg
batch_size: 8              # images decoded, detected and predicted together
network_batch: auto        # at most this many faces per forward pass (auto: 4 on the CPU, where larger
                           # batches run slower per face; no limit on a GPU); null: the whole batch at once
num_workers: 0             # DataLoader workers decoding and detecting
device: cpu
progress: true

hydra:
  run:
    dir: ${out}
  output_subdir: null
  job:
    chdir: false
