"""cariface: landmark detection and 3D face reconstruction for caricatures.

``from cariface import Predictor`` gives the user facade (:mod:`cariface.api`);
it is imported on first use so that ``import cariface`` stays light.
"""

from cariface.version import __version__

_FACADE = ("Predictor", "Prediction")


def __getattr__(name: str):
    if name in _FACADE:
        from cariface import api  # the facade loads torch: only when asked for

        return getattr(api, name)
    raise AttributeError(f"module 'cariface' has no attribute {name!r}")


__all__ = ["__version__", *_FACADE]
