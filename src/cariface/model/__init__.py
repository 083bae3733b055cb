"""The paper's network and the parametric deformation space.

Network (docs/training.md): ``encoder.Encoder`` (ResNet -> 216), ``decoder.ShapeDecoder``
(210 -> 300 -> 500 -> 9V, PCA-initialised), ``pose.PoseHead``, ``silhouette`` (contour
landmark update), ``losses`` (E_ver, E_lan), ``module.CariFaceModule`` (LightningModule),
``inference.Predictor`` (checkpoint -> landmarks, mesh, pose).
Deformation space: ``reference_set``, ``fitting`` (Eq. 5), ``pca`` (DR PCA, ``load_or_build_pca``), ``space``.

Nothing is imported here, so ``import cariface.model.losses`` stays light.
"""
