defaults:
  - default
accelerator: gpu
devices: 1
precision: 32-true         # the mesh solve always runs in float32 outside autocast
