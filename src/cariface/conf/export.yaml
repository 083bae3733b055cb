# python -m cariface.export ckpt_path=CKPT out=model.onnx
# The network through to the 68 landmarks (crop pixels), the pose and the landmark vertex ids as one ONNX
# graph (the landmark rows of the mesh solve are constant matrices). docs/predict.md
ckpt_path: ???
out: ???
opset: 17
dtype: float32             # of the constant solve rows (float64: closer to torch, much slower in ONNX Runtime; docs/predict.md)
check: true                # run ONNX Runtime on a random batch and compare with the torch path

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
