"""The way from a picture to files, one floor at a time (the facade over it is :mod:`cariface.api`).

    picture   images.as_rgb                 path or array -> (H, W, 3) uint8 RGB
    face box  faces.find_face               given landmarks / given box / detector + calibration / whole picture
    crop      faces.crop_tensor             the checkpoint's crop rule -> (3, S, S) normalised input
    network   CariFaceNet.infer             landmarks (and the mesh of each picture's last pass)
    refine    refinement.refine             re-crop around the predicted landmarks, predict again
    mesh      passes.run_passes(mesh_fit=)  the mesh consistency step (none by default: the network's mesh)
    result    prediction.prediction_from    -> Prediction (image px landmarks, posed mesh, pose, ...)
    files     Prediction.save, folder       NAME.txt / .obj / _canonical.obj / .json / _overlay.jpg, summary.json

Nothing here imports the network's modules: the Predictor loads them with a checkpoint, so
``import cariface.api`` costs little more than ``import torch`` (docs/benchmarks.md).
"""
