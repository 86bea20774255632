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


def shift_light_cycles(src: str | os.PathLike, dst: str | os.PathLike, fraction: float = 0.5) -> str:
    """Copy CommonRoad file `src` to `dst` with every light's cycle moved by `fraction` of its length: a recording
    whose signal timing does not match its traffic (what `predictor.lights.LightCheck` is for). The copy's benchmark
    id has "Shifted" after its map name (so that both files can be evaluated in one run). Returns that id."""
    from dataclasses import replace

    from sim.commonroad import load_commonroad

    if not (0.0 <= fraction < 1.0):
        raise ValueError(f"--fraction = {fraction!r}; expected a share of the cycle in [0, 1)")
    sc = load_commonroad(src)
    lights = [replace(lt, offset_s=round(lt.offset_s + fraction * lt.cycle_s, 6) % lt.cycle_s) for lt in sc.lanemap.lights]
    bid = shifted_id(sc.benchmark_id)
    write_commonroad(dst, sc.lanemap.with_lights(lights), sc.tracks, sc.dt, bid)
    return bid


def shifted_id(benchmark_id: str) -> str:
    """`benchmark_id` with "Shifted" appended to its map name (commonroad-io's `ScenarioID`)."""
    import warnings

    from commonroad.scenario.scenario import ScenarioID

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sid = ScenarioID.from_benchmark_id(benchmark_id, "2020a")
        sid.map_name = f"{sid.map_name}Shifted"
        return str(sid)


def main(argv: list[str] | None = None) -> int:
    """`python -m experiments.commonroad_files shift-lights SRC DST [--fraction 0.5]`."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m experiments.commonroad_files",
                                description="CommonRoad file tools")
    sub = p.add_subparsers(dest="cmd", required=True)
    sh = sub.add_parser("shift-lights", help="copy a file with every light's cycle moved by a share of its length")
    sh.add_argument("src")
    sh.add_argument("dst")
    sh.add_argument("--fraction", type=float, default=0.5, help="share of each cycle (default 0.5: red where green was)")
    args = p.parse_args(argv)
    try:
        print(f"wrote {args.dst} ({shift_light_cycles(args.src, args.dst, args.fraction)})")
    except (ValueError, OSError) as exc:
        print(f"python -m experiments.commonroad_files: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
