"""The package's version (``cariface.__version__``), recorded in every prediction's JSON."""

__version__ = "0.1.0"
