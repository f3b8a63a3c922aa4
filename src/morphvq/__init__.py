"""morphvq: automatic landmarks on 3D surface meshes from unsupervised deep functional maps."""

__version__ = "0.1.0"

__all__ = ["__version__"]
