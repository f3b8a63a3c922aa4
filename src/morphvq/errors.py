"""Exceptions raised at the package boundary.

Every error names the offending file (when there is one) and says how to fix it, so a user
with a folder of hundreds of meshes can act on a single line of output.
"""

from __future__ import annotations

__all__ = [
    "MorphvqError",
    "MeshError",
    "LandmarkError",
    "ConfigError",
    "CacheError",
    "CheckpointError",
    "NotFittedError",
    "TrainingError",
    "OutputError",
]


class MorphvqError(Exception):
    """Base class of every error this package raises on purpose."""


class MeshError(MorphvqError, ValueError):
    """A mesh file cannot be read or is unusable (names the file and the fix)."""


class LandmarkError(MorphvqError, ValueError):
    """A landmark file cannot be read or does not match what is expected."""


class ConfigError(MorphvqError, ValueError):
    """A configuration value or option string is invalid."""


class CacheError(MorphvqError):
    """A cache entry is unreadable; callers recompute instead of trusting it."""


class CheckpointError(MorphvqError, ValueError):
    """A model checkpoint is corrupt, tampered with or from another program."""


class NotFittedError(MorphvqError, RuntimeError):
    """An estimator was used before ``fit``."""


class TrainingError(MorphvqError, RuntimeError):
    """Training cannot go on (non-finite loss); the last checkpoint is kept."""


class OutputError(MorphvqError, OSError):
    """An output could not be written (disk full, quota); nothing half-written is left."""
