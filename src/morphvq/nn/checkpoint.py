"""Checkpoint files: plain types only, an integrity digest, atomic writes.

A file is ``torch.save`` of ``{"format", "version", "sha256", "payload"}`` where ``payload``
is the ``torch.save`` bytes of a dict of tensors, numbers, strings, lists and dicts (model and
optimizer state, epoch, step, RNG states, configs). Both levels are read with
``torch.load(weights_only=True)``, so no code from the file ever runs. The SHA-256 of the
payload bytes detects corruption and edits; it is an integrity check, not a signature (anyone
who can write the file can also recompute the digest).
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
import struct
import zipfile
from pathlib import Path
from typing import Any

import torch

from ..atomic import atomic_path
from ..errors import CheckpointError

__all__ = ["CHECKPOINT_FORMAT", "CHECKPOINT_VERSION", "load_checkpoint", "save_checkpoint"]

CHECKPOINT_FORMAT = "morphvq-checkpoint"
CHECKPOINT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` atomically to ``path`` (a temp file, then ``os.replace``).

    Raises
    ------
    CheckpointError
        If the payload holds something other than plain types and tensors.
    """
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    _check_plain(data, "payload to save")
    record = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "sha256": hashlib.sha256(data).hexdigest(),
        "payload": torch.frombuffer(bytearray(data), dtype=torch.uint8),
    }
    with atomic_path(path) as tmp:
        torch.save(record, tmp)
        with open(tmp, "rb+") as handle:
            os.fsync(handle.fileno())
    return Path(path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu"):
    """Read and verify a checkpoint written by :func:`save_checkpoint`.

    Returns
    -------
    dict
        The payload.

    Raises
    ------
    CheckpointError
        If the file is missing, not a morphvq checkpoint, of another version, or its
        payload does not match its SHA-256 digest (corrupt or edited).
    """
    path = Path(path)
    if path.is_dir():
        raise CheckpointError(f"{path}: is a folder; pass the model file (.pt) inside it")
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except _NOT_A_CHECKPOINT as exc:
        raise CheckpointError(
            f"{path}: not a readable morphvq checkpoint ({type(exc).__name__}: "
            f"{_safe_reason(exc)}); train a model with "
            "`morphvq train` or pass the right file"
        ) from exc
    if not isinstance(record, dict) or record.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: not a morphvq checkpoint (no '{CHECKPOINT_FORMAT}' format tag); "
            "foreign model files (e.g. the authors' .pth) cannot be loaded"
        )
    if record.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {record.get('version')!r} is not supported "
            f"(this morphvq reads version {CHECKPOINT_VERSION}); retrain the model"
        )
    payload = record.get("payload")
    if not isinstance(payload, torch.Tensor) or payload.dtype != torch.uint8:
        raise CheckpointError(f"{path}: checkpoint payload is missing or malformed")
    data = payload.numpy().tobytes()
    if hashlib.sha256(data).hexdigest() != record.get("sha256"):
        raise CheckpointError(
            f"{path}: checkpoint digest mismatch: the file is corrupt or was modified; "
            "restore it or retrain"
        )
    try:
        return torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile) as exc:
        raise CheckpointError(f"{path}: checkpoint payload unreadable ({exc})") from exc


# What torch.load raises on a file that is no checkpoint: random bytes end in IndexError or
# KeyError as often as in UnpicklingError; a truncated zip in OSError(EINVAL) from C++.
_NOT_A_CHECKPOINT = (
    pickle.UnpicklingError,
    RuntimeError,
    EOFError,
    zipfile.BadZipFile,
    ValueError,
    IndexError,
    KeyError,
    TypeError,
    AttributeError,
    OverflowError,
    struct.error,
    OSError,
)


def _check_plain(data: bytes, what: str) -> None:
    try:
        torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(f"{what} holds non-plain objects: {exc}") from exc


def _safe_reason(error: Exception) -> str:
    """First line of torch's message, without its advice to load unsafely (never follow it)."""
    text = str(error).splitlines()[0] if str(error) else ""
    if "weights_only" in text.lower():
        return "not a torch checkpoint"
    return text.split(". This is an internal")[0]
