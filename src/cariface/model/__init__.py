"""The paper's network (the parametric deformation space it decodes into is :mod:`cariface.space`).

Network (docs/training.md): ``network.CariFaceNet`` (a plain ``torch.nn.Module``: ``encoder.Encoder``
ResNet -> 216, ``decoder.ShapeDecoder`` 210 -> 300 -> 500 -> 9V PCA-initialised, ``pose.PoseHead``,
the optional ``landmark_head``, the mesh solve, the contour rule of ``silhouette``, and its one
inference call ``infer`` returning a ``net_output.NetOutput``); ``module.CariFaceModule`` (the
LightningModule that trains it: ``losses`` E_ver / E_lan, ``lr_schedule``, ``hparams``,
``test_outputs``); ``baselines`` (the Table 2 rows); ``checkpoint`` (``load_network``: the plain
network from a checkpoint alone, no Lightning) and ``module_classes`` (``load_module``: the
LightningModule); ``input_spec`` (the crop a checkpoint expects); ``landmark_graph`` (the ONNX
export's network).

Nothing is imported here, so ``import cariface.model.losses`` stays light.
"""
