"""cariface: landmark detection and 3D face reconstruction for caricatures."""

__version__ = "0.1.0"
