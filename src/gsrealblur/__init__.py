"""gs-realblur: aligned real blurry / rendered sharp pairs from two phone videos via 3D Gaussian Splatting."""

__version__ = "0.1.0"
