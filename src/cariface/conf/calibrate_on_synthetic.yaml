# python -m cariface.detect.calibrate_on_synthetic root=SYNTH_DIR [detector=NAME] [num=N] [upscale=K] [out=FILE]
# Fits a face detector's box calibration on labelled synthetic images, never on the real ones (docs/predict.md).
defaults:
  - _self_
  - override hydra/hydra_logging: none
  - override hydra/job_logging: none

root: ???                  # release-layout folder of labelled images (what cariface.synth writes)
detector: dlib_hog         # a name of cariface.detect.DETECTORS (blazeface, dlib_hog, dlib_mmod, opencv_haar)
split: train               # which list of root to read
num: 300                   # images used: the first num of the list
upscale: 1.0               # images enlarged by this factor first (small synthetic renders vs large real pictures)
out: null                  # also write the printed JSON to this file

hydra:
  run:
    dir: .                 # write nothing of Hydra's own into the cwd
  output_subdir: null
  job:
    chdir: false
