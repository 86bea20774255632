"""Atomic file output: every file is written under a temporary name in its folder, then renamed into place."""

from __future__ import annotations

import io
import os
import tempfile
import zipfile
from pathlib import Path

import cv2
import numpy as np


def _temp_path(path: Path, suffix: str = ".tmp") -> Path:
    """A fresh temporary name next to `path` (same filesystem, so `os.replace` is atomic), ending in `suffix`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)  # mkstemp makes 0600; give the final file the usual permissions
    return Path(name)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically (temp file, fsync, rename); returns the path."""
    path = Path(path)
    tmp = _temp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 `text` to `path` atomically; returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"))


NPZ_DATE_TIME = (1980, 1, 1, 0, 0, 0)  # every member's zip time stamp: the same arrays give the same bytes


def atomic_savez(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """Save arrays as a compressed `.npz` at `path` atomically; returns the path.

    The layout of `np.savez_compressed` (one deflated `NAME.npy` per array, readable by `np.load`), but each
    member carries the fixed time stamp NPZ_DATE_TIME instead of the write time, so the same arrays give a
    byte-identical file on any machine and at any time. Object arrays are refused (nothing is pickled).
    """
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=NPZ_DATE_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(arr), allow_pickle=False)
    return atomic_write_bytes(path, buf.getvalue())


class AtomicVideoWriter:
    """An mp4 (codec 'mp4v') written under a temporary name and renamed to `path` on `close()`.

    Use as a context manager: on an exception the temporary file is deleted and nothing appears at
    `path`. Frames are RGB uint8 (H, W, 3) of the size given at construction.
    """

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int]) -> None:
        """Open the writer.

        Args:
            path: final file name (.mp4).
            fps: frames per second [1/s].
            size: (width, height) [px].
        """
        if not (fps > 0):
            raise ValueError(f"AtomicVideoWriter fps = {fps!r}; expected > 0")
        self.path = Path(path)
        self.size = (int(size[0]), int(size[1]))
        self._tmp = _temp_path(self.path, suffix=".tmp.mp4")  # cv2 picks the container by extension
        self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), self.size)
        if not self._writer.isOpened():
            self._tmp.unlink(missing_ok=True)
            raise ValueError(f"AtomicVideoWriter: cv2 cannot open an mp4v writer for {self.path}")
        self.frames = 0

    def write(self, rgb: np.ndarray) -> None:
        """Append one RGB frame (H, W, 3) uint8."""
        if rgb.shape[:2] != (self.size[1], self.size[0]) or rgb.ndim != 3:
            raise ValueError(f"AtomicVideoWriter.write: frame shape {rgb.shape}; expected {self.size[::-1] + (3,)}")
        self._writer.write(cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR))
        self.frames += 1

    def close(self) -> Path:
        """Finish the file and move it into place; returns the final path."""
        self._writer.release()
        os.replace(self._tmp, self.path)
        return self.path

    def abort(self) -> None:
        """Drop the partial file."""
        self._writer.release()
        self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> AtomicVideoWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def nearest_existing(path: Path) -> Path:
    """`path` itself or its nearest ancestor that exists."""
    probe = path.absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def _probe_writable(folder: Path, flag: str, target: Path) -> None:
    """Create and delete a temporary file in `folder` (os.access is not enough for root or read-only mounts)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".trajpred-probe.", dir=folder)
    except OSError as exc:
        raise ValueError(f"{flag} {target}: cannot write in {folder} ({exc.strerror or exc}); expected a writable folder") from None
    os.close(fd)
    os.unlink(name)


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> None:
    """Refuse, before any work, an output folder that cannot be created or written; creates nothing.

    Raises:
        ValueError: naming `flag` and the path (an existing file, a file on the way, no write permission).
    """
    if str(path).strip() == "":
        raise ValueError(f"{flag} is empty; expected a folder name")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p}: is an existing file; expected a folder (give a new or folder name)")
    probe = nearest_existing(p)
    if not probe.is_dir():
        raise ValueError(f"{flag} {p}: {probe} is a file, not a folder; expected a folder path")
    _probe_writable(probe, flag, p)


def check_output_file(path: str | os.PathLike, flag: str = "--out") -> None:
    """Refuse, before any work, an output file that is a folder or lies where it cannot be written."""
    if str(path).strip() == "":
        raise ValueError(f"{flag} is empty; expected a file name")
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{flag} {p}: is a folder; expected a file name")
    probe = nearest_existing(p.parent)
    if not probe.is_dir():
        raise ValueError(f"{flag} {p}: {probe} is a file, not a folder; expected a file path in a folder")
    _probe_writable(probe, flag, p)


def check_input_file(path: str | os.PathLike, flag: str) -> None:
    """Refuse a missing, unreadable or folder input path before any work."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{flag} {p}: no such file")
    if p.is_dir():
        raise ValueError(f"{flag} {p}: is a folder; expected a file")
    if not os.access(p, os.R_OK):
        raise ValueError(f"{flag} {p}: not readable (permission denied)")


def remove_empty_dirs(path: Path, stop: Path) -> None:
    """Remove `path` and its empty parents up to (not including) `stop`, when they are empty.

    A `path` that is not a folder (an output file never written) starts the walk at its parent.
    """
    path, stop = path.absolute(), stop.absolute()
    if not path.is_dir():
        path = path.parent
    while path != stop and path.is_dir() and not any(path.iterdir()):
        path.rmdir()
        path = path.parent
