"""Checkpoint files: the predictor package returns state dicts, this module writes them.

A checkpoint is written atomically (temporary file in the same folder, fsync, rename) with the usual
permissions (0666 masked by the umask, so 0644 by default; `tempfile` alone would leave 0600).
"""

from __future__ import annotations

import io
import os
from pathlib import Path

from experiments.io import atomic_write_bytes


def save_checkpoint(obj: dict, path: str | os.PathLike) -> Path:
    """torch.save `obj` (a checkpoint dict of tensors and plain values) to `path` atomically; returns the path."""
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return atomic_write_bytes(path, buf.getvalue())
