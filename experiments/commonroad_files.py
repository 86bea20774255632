"""CommonRoad files on disk: `write_commonroad` writes what `sim.commonroad.commonroad_xml` builds (atomically)."""

from __future__ import annotations

import io
import os

from experiments.io import atomic_write_bytes
from sim.commonroad import Track, commonroad_xml


def write_commonroad(path_or_buffer: str | os.PathLike | io.IOBase, lanemap, tracks: tuple[Track, ...] | list[Track],
                     dt: float, benchmark_id: str) -> None:
    """Write a 2020a CommonRoad file (commonroad-io's writer, see `sim.commonroad_write`).

    A path is written atomically (temporary file, then rename); a binary or text buffer is written in place.
    """
    data = commonroad_xml(lanemap, tracks, dt, benchmark_id)
    if hasattr(path_or_buffer, "write"):
        try:
            path_or_buffer.write(data)
        except TypeError:
            path_or_buffer.write(data.decode("utf-8"))
        return
    atomic_write_bytes(path_or_buffer, data)
