"""The paper's Table 2 rows beside the network: other shape representations, and dlib's ERT.

``networks``       plain networks (no Lightning): :class:`~.networks.FixedDRPCANet` (DR-PCA),
                   :class:`~.networks.VertexPCANet` (V-PCA), :class:`~.networks.LandmarkPCANet` (L-PCA),
                   each a :class:`cariface.model.network.CariFaceNet` with another shape representation
``modules``        their LightningModules (``FixedDRPCAModule``, ``VertexPCAModule``, ``LandmarkPCAModule``):
                   :class:`cariface.model.module.CariFaceModule`'s training and test code, plus the
                   fixed bases fitted from the training split
``ert``            ``ERTModule``: dlib's ERT trained, cached and tested inside the training pipeline
``ert_predictor``  ``ERTBaseline``, the dlib shape predictor itself
``linear_basis``   ``LinearBasis`` (a fixed PCA map) and ``pca_basis``, shared by the rows
``point_regressor`` ``PointRegressorNet``: the 2D landmark regressors' base (crop -> 68 points, no mesh)
``dan``, ``vcnn``  ``DANNet`` (DAN, Kowalski et al. 2017) and ``VCNNNet`` (the vanilla CNN of Wu et al.
                   2017), plain networks; ``regressor_modules`` their ``DANModule`` and ``VCNNModule``

Nothing is imported here, so ``import cariface.model.baselines.networks`` stays free of Lightning.

Adding a row (e.g. ``Foo``):

1. a network ``FooNet(CariFaceNet)`` in ``networks.py`` (or its own module) that overrides
   :meth:`~cariface.model.network.CariFaceNet.decode_code` (code -> vertices, pose, optional dr),
   keeping the constructor's arguments; add it to ``NETWORK_CLASSES`` in
   :mod:`cariface.model.checkpoint`, so that a checkpoint of it loads without Lightning;
2. a ``FooModule(CariFaceModule)`` in ``modules.py`` (or its own module) with
   ``network_class = FooNet`` and whatever training-time step it changes (a basis fitted in
   ``fit_representation``, a loss in ``_losses``); add it to ``MODULE_CLASSES`` in
   :mod:`cariface.model.module_classes`, the allow-list a config's ``model._target_`` and a
   checkpoint's class name are resolved with; a method with no network (like ERT) is a
   LightningModule of its own with ``from_checkpoint_dict``;
3. an experiment ``conf/experiment/table2_foo.yaml`` naming the module in ``model._target_``,
   and a row in ``tests/train/test_table2.py``.
"""
