"""Every malformed input tried on trajpred, with what each must say; also writes docs/malformed_inputs.md.

Each case builds its input in a fresh folder and runs it through the real entry point: the CLI
(`experiments.cli.main`) where a command reads the input, else the loader a program calls
(`sim.scenario.load_scenario` for scenario files and the drive scripts they name: no command reads
those yet). Regenerate the table with ``python -m tests.experiments.malformed_cases`` from the repo root.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CR_FILE = ROOT / "tests" / "data" / "clean_2018b_dt025.xml"
TEST_DATA = ROOT / "tests" / "data"
UNWRITABLE = "/sys/trajpred-test/out"  # sysfs refuses new files, even for root


@dataclass(frozen=True)
class Case:
    """One malformed input: its class, a description, how to build it, and what the message must name."""

    kind: str  # flag | path | data file | scenario file | drive script
    what: str
    make: Callable[[Path], list[str] | Callable[[], object]]  # tmp -> CLI argv, or a loader call
    expect: tuple[str, ...]  # substrings of the one-line message
    code: int = 2  # exit status (a loader error counts as 2, what the CLI returns for it)


@dataclass(frozen=True)
class Outcome:
    """What a case gave: exit status, the stderr text (or the loader's message) and whether a traceback escaped."""

    code: int
    message: str
    traceback: bool


def run_case(case: Case, tmp: Path) -> Outcome:
    """Build and run `case` in folder `tmp` (the working directory during the run)."""
    from experiments.cli import main

    old = Path.cwd()
    os.chdir(tmp)
    err = io.StringIO()
    try:
        target = case.make(tmp)
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            if callable(target):
                try:
                    target()
                    return Outcome(0, err.getvalue().strip(), False)
                except ValueError as exc:
                    return Outcome(2, str(exc), False)
            code = main(target)
        return Outcome(code, err.getvalue().strip(), False)
    except BaseException as exc:  # noqa: BLE001 - an escaping exception is what this records
        tb = "".join(traceback.format_exception_only(type(exc), exc)).strip()
        return Outcome(-1, f"TRACEBACK {tb}", True)
    finally:
        os.chdir(old)


# ------------------------------------------------------------------------------------------ builders
def _write(path: Path, data: str | bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    (path.write_bytes if isinstance(data, bytes) else path.write_text)(data)
    return path


def _collected(tmp: Path, name: str = "data", seed: int = 0, episodes: int = 2) -> Path:
    """A small real collection (2 episodes of 1 s) in tmp/name."""
    from experiments.collect import collect

    collect(episodes, 1, tmp / name, seed=seed, seconds=1, progress=False)
    return tmp / name


def _damaged(tmp: Path, how: str) -> Path:
    import numpy as np

    d = _collected(tmp)
    ep = d / "episode_00001.npz"
    if how == "truncated":
        ep.write_bytes(ep.read_bytes()[:2000])
    else:
        with np.load(ep) as z:
            arrays = {k: z[k] for k in z.files}
        if how == "missing":
            del arrays["speed"]
        elif how == "lengths":
            arrays["x"] = arrays["x"][:-3]
        elif how == "meta":
            arrays["meta"] = np.array("{not json")
        np.savez(ep, **arrays)
    return d


def _mixed(tmp: Path) -> Path:
    d, other = _collected(tmp), _collected(tmp, "other", seed=7)
    (d / "episode_00001.npz").write_bytes((other / "episode_00001.npz").read_bytes())
    return d


def _legacy(tmp: Path) -> Path:
    import numpy as np

    d = _collected(tmp)
    for ep in d.glob("episode_*.npz"):
        with np.load(ep) as z:
            arrays = {k: z[k] for k in z.files}
        arrays["meta"] = np.array('{"frame_dt": 0.1, "map": "multilane", "scenario": "lane_change", "schema_version": 1, '
                                  '"seed": 1, "town_seed": null}')
        np.savez(ep, **arrays)
    (d / "collect.json").unlink()
    return d


SCENARIO = """name = "bad"
map = "{map}"
duration_s = {duration}
{top}
[player]
start = {{ lane = {lane}, s = 80.0, speed = {speed} }}
{player}
{rest}
"""


def _scenario(tmp: Path, *, top: str = "", lane: int = 25, speed: str = "10.0", player: str = "", rest: str = "",
              script: str | bytes | None = None, map: str = "intersection", duration: str = "2.0") -> Callable[[], object]:
    from sim.scenario import load_scenario

    if script is not None:
        _write(tmp / "drive.toml", script)
        player += '\nscript = "drive.toml"'
    path = _write(tmp / "bad.toml", SCENARIO.format(top=top, lane=lane, speed=speed, player=player, rest=rest,
                                                             map=map, duration=duration))
    return lambda: load_scenario(path)


def _loader(path: Path) -> Callable[[], object]:
    from sim.scenario import load_scenario

    return lambda: load_scenario(path)


def _run(tmp: Path, **kw) -> Callable[[], object]:
    """A scenario that loads, run closed loop for its 2 s (for values only the physics would meet)."""
    from controllers.build import run_episode

    load = _scenario(tmp, **kw)
    return lambda: run_episode(load())


def _events(body: str) -> str:
    return f"[[events]]\n{body}\n"


def _recording(steer: str, rate: str = "10.0") -> str:
    return f"[recording]\nrate_hz = {rate}\nsteer = [{steer}]\npedal = [0.2, 0.2]\n"


def _file(tmp: Path) -> str:
    return str(_write(tmp / "afile", "x"))


C = Case
CASES: list[Case] = [
    # ---- flags: ranges, types, usage
    C("flag", "collect --seed -1", lambda t: ["collect", "--seed", "-1", "--out", "o"], ("--seed", "-1")),
    C("flag", "drive --town-seed -1", lambda t: ["drive", "--town-seed", "-1", "--out", "o"], ("--town-seed", "-1")),
    C("flag", "collect --seed x (not an int)", lambda t: ["collect", "--seed", "x", "--out", "o"], ("--seed", "'x'")),
    C("flag", "collect --episodes 0", lambda t: ["collect", "--episodes", "0", "--out", "o"], ("--episodes", "0")),
    C("flag", "collect --workers 0", lambda t: ["collect", "--workers", "0", "--out", "o"], ("--workers", "0")),
    C("flag", "collect --seconds nan", lambda t: ["collect", "--seconds", "nan", "--out", "o"], ("--seconds", "nan")),
    C("flag", "collect --seconds 1e308", lambda t: ["collect", "--seconds", "1e308", "--out", "o"], ("--seconds", "1e+308")),
    C("flag", "drive --seconds 0", lambda t: ["drive", "--seconds", "0", "--out", "o"], ("--seconds", "'0'")),
    C("flag", "drive --seconds 1e308", lambda t: ["drive", "--seconds", "1e308", "--out", "o"], ("--seconds", "1e+308")),
    C("flag", "drive --width 0", lambda t: ["drive", "--width", "0", "--out", "o"], ("--width", "0")),
    C("flag", "drive --depth-noise 0.05 (one number)", lambda t: ["drive", "--depth-noise", "0.05", "--perception", "camera",
                                                                  "--out", "o"], ("--depth-noise", "'0.05'", "SIGMA_M,REL")),
    C("flag", "drive --depth-noise 0,11", lambda t: ["drive", "--depth-noise", "0,11", "--perception", "camera", "--out", "o"],
      ("--depth-noise", "'0,11'", "[0, 10]")),
    C("flag", "drive --depth-noise without --perception camera", lambda t: ["drive", "--depth-noise", "0.05,0.01", "--out",
                                                                            "o"], ("--depth-noise", "0.05,0.01", "--perception camera")),
    C("flag", "reproduce --depth-noise without --perception camera", lambda t: ["reproduce", "--depth-noise", "0,0.02",
                                                                                "--out", "o"], ("--depth-noise = 0,0.02", "--perception camera")),
    C("flag", "drive nope (unknown scenario)", lambda t: ["drive", "nope", "--out", "o"], ("nope", "known scenarios")),
    C("flag", "drive --commonroad F with a scenario name", lambda t: ["drive", "lane_change", "--commonroad", str(CR_FILE),
                                                                    "--out", "o"], ("--commonroad",)),
    C("flag", "train policy --epochs 0", lambda t: ["train", "policy", "--data", "d", "--out", "m.pt", "--epochs", "0"],
      ("--epochs", "0")),
    C("flag", "train policy --lr nan", lambda t: ["train", "policy", "--data", "d", "--out", "m.pt", "--lr", "nan"],
      ("--lr", "nan")),
    C("flag", "train rnn --val-fraction 1.5", lambda t: ["train", "rnn", "--data", "d", "--out", "m.pt",
                                                         "--val-fraction", "1.5"], ("--val-fraction", "1.5")),
    C("flag", "train rnn --batch-size -1", lambda t: ["train", "rnn", "--data", "d", "--out", "m.pt", "--batch-size",
                                                      "-1"], ("--batch-size", "-1")),
    C("flag", "reproduce --seeds -1", lambda t: ["reproduce", "--seeds", "-1", "--out", "o"], ("--seeds", "-1")),
    C("flag", "reproduce --validation -2", lambda t: ["reproduce", "--validation", "-2", "--out", "o"],
      ("--validation", "-2")),
    C("flag", "reproduce --validation 2 (held-out towns)", lambda t: ["reproduce", "--validation", "2", "--out", "o"],
      ("--validation", "2", "--town-seed0 below 100000")),
    C("flag", "reproduce --town-seed0 -5", lambda t: ["reproduce", "--town-seed0", "-5", "--out", "o"],
      ("--town-seed0", "-5")),
    C("flag", "bench soak --minutes 1e308", lambda t: ["bench", "soak", "--minutes", "1e308"], ("--minutes", "1e+308")),
    C("flag", "bench soak --cars 1000", lambda t: ["bench", "soak", "--cars", "1000"], ("--cars", "1000")),
    C("flag", "evaluate-real --finetune --calibrate-passes -1",
      lambda t: ["evaluate-real", str(CR_FILE), "--out", "o", "--finetune", "--calibrate-passes", "-1"],
      ("--calibrate-passes", "-1")),
    C("flag", "evaluate-real --finetune --finetune-fold 2",
      lambda t: ["evaluate-real", str(CR_FILE), "--out", "o", "--finetune", "--finetune-fold", "2"], ("--finetune-fold", "2")),
    C("flag", "trajpred fly (unknown command)", lambda t: ["fly"], ("invalid choice", "'fly'")),
    # ---- paths
    C("path", "drive --out an existing file", lambda t: ["drive", "--out", _file(t)], ("--out", "afile", "existing file")),
    C("path", "collect --out an existing file", lambda t: ["collect", "--out", _file(t)], ("--out", "existing file")),
    C("path", "reproduce --out an existing file", lambda t: ["reproduce", "--quick", "--out", _file(t)],
      ("--out", "existing file")),
    C("path", "evaluate-real --out an existing file", lambda t: ["evaluate-real", str(CR_FILE), "--out", _file(t)],
      ("--out", "existing file")),
    C("path", "collect --out '' (empty)", lambda t: ["collect", "--out", ""], ("--out", "empty")),
    C("path", "collect --out under a file (afile/sub)", lambda t: ["collect", "--out", _file(t) + "/sub"],
      ("--out", "is a file")),
    C("path", "collect --out in a read-only place", lambda t: ["collect", "--out", UNWRITABLE], ("--out", "/sys")),
    C("path", "drive --out in a read-only place", lambda t: ["drive", "--out", UNWRITABLE], ("--out", "/sys")),
    C("path", "evaluate-real --out in a read-only place", lambda t: ["evaluate-real", str(CR_FILE), "--out", UNWRITABLE],
      ("--out", "/sys")),
    C("path", "train rnn --out in a read-only place", lambda t: ["train", "rnn", "--data", str(_collected(t)), "--out",
                                                                 UNWRITABLE + "/m.pt"], ("--out", "/sys")),
    C("path", "train rnn --out a folder", lambda t: ["train", "rnn", "--data", str(_collected(t)), "--out", str(t)],
      ("--out", "is a folder")),
    C("path", "train rnn --report a folder", lambda t: ["train", "rnn", "--data", str(_collected(t)), "--out", "m.pt",
                                                        "--report", str(t)], ("--report", "is a folder")),
    C("path", "drive --commonroad a folder", lambda t: ["drive", "--commonroad", str(t), "--out", "o"],
      ("--commonroad", "is a folder")),
    C("path", "drive --commonroad a missing file", lambda t: ["drive", "--commonroad", "missing.xml", "--out", "o"],
      ("--commonroad", "missing.xml", "no such file")),
    C("path", "evaluate-real FILES a folder", lambda t: ["evaluate-real", str(t), "--out", "o"], ("FILES", "is a folder")),
    C("path", "evaluate-real FILES a missing file", lambda t: ["evaluate-real", "missing.xml", "--out", "o"],
      ("FILES", "missing.xml")),
    C("path", "reproduce --policy-net a missing file", lambda t: ["reproduce", "--quick", "--policy-net", "none.pt",
                                                                  "--out", "o"], ("--policy-net", "none.pt")),
    C("path", "train rnn --data a missing folder", lambda t: ["train", "rnn", "--data", "nodata", "--out", "m.pt"],
      ("--data", "nodata", "no such folder")),
    C("path", "train rnn --data a file", lambda t: ["train", "rnn", "--data", _file(t), "--out", "m.pt"],
      ("--data", "is a file")),
    C("path", "train rnn --data an empty folder", lambda t: ["train", "rnn", "--data", str(t), "--out", "m.pt"],
      ("--data", "no episode_*.npz")),
    # ---- data files
    C("data file", "train --data with a truncated episode", lambda t: ["train", "rnn", "--data", str(_damaged(t, "truncated")),
                                                                     "--out", "m.pt"], ("episode_00001.npz", "not a readable")),
    C("data file", "train --data with an episode missing an array", lambda t: ["train", "rnn", "--data",
      str(_damaged(t, "missing")), "--out", "m.pt"], ("episode_00001.npz", "'speed'")),
    C("data file", "train --data with arrays of different lengths", lambda t: ["train", "rnn", "--data",
      str(_damaged(t, "lengths")), "--out", "m.pt"], ("episode_00001.npz", "'x'", "shape")),
    C("data file", "train --data with a meta that is not JSON", lambda t: ["train", "rnn", "--data",
      str(_damaged(t, "meta")), "--out", "m.pt"], ("episode_00001.npz", "meta")),
    C("data file", "train --data mixing two collections", lambda t: ["train", "rnn", "--data", str(_mixed(t)), "--out",
                                                                    "m.pt"], ("episode_00001.npz", "seed", "collect.json")),
    C("data file", "collect resumes a folder of another --seed", lambda t: ["collect", "--episodes", "2", "--seconds", "1",
      "--seed", "5", "--workers", "1", "--out", str(_collected(t))], ("--seed", "0", "5", "use a new --out")),
    C("data file", "collect resumes a folder of other --seconds", lambda t: ["collect", "--episodes", "2", "--seconds", "2",
      "--workers", "1", "--out", str(_collected(t))], ("--seconds", "1.0", "2.0", "use a new --out")),
    C("data file", "collect resumes a folder without recorded configuration", lambda t: ["collect", "--episodes", "2",
      "--seconds", "1", "--workers", "1", "--out", str(_legacy(t))], ("episode_00000.npz", "no collection configuration")),
    C("data file", "collect resumes a folder with a corrupt collect.json", lambda t: ["collect", "--episodes", "2",
      "--seconds", "1", "--workers", "1", "--out", str(_write(_collected(t) / "collect.json", "{").parent)],
      ("collect.json", "JSON")),
    C("data file", "collect resumes over a truncated episode: recomputed", lambda t: ["collect", "--episodes", "2",
      "--seconds", "1", "--workers", "1", "--out", str(_damaged(t, "truncated"))], ("warning", "episode_00001.npz",
                                                                                    "recomputing"), code=0),
    C("data file", "drive --commonroad a truncated XML", lambda t: ["drive", "--commonroad", str(TEST_DATA / "truncated.xml"),
                                                                  "--out", "o"], ("truncated.xml",)),
    C("data file", "drive --commonroad an XML entity bomb", lambda t: ["drive", "--commonroad",
      str(TEST_DATA / "entity_bomb.xml"), "--out", "o"], ("entity_bomb.xml",)),
    C("data file", "drive --commonroad a binary file", lambda t: ["drive", "--commonroad",
      str(_write(t / "bin.xml", bytes(range(256)) * 4)), "--out", "o"], ("bin.xml",)),
    C("data file", "drive --follow an id not in the file", lambda t: ["drive", "--commonroad", str(CR_FILE), "--follow",
                                                                     "999999", "--out", "o"], ("--follow", "999999")),
    C("data file", "evaluate-real --policy-net a text file", lambda t: ["evaluate-real", str(CR_FILE), "--policy-net",
      str(_write(t / "net.pt", "not a checkpoint")), "--out", "o"], ("net.pt",)),
    # ---- scenario files (sim.scenario.load_scenario)
    C("scenario file", "binary (non-UTF-8) scenario TOML", lambda t: _loader(_write(t / "bin.toml", b"\xff\xfe\x00name")),
      ("bin.toml", "UTF-8")),
    C("scenario file", "scenario TOML with a syntax error", lambda t: _loader(_write(t / "syn.toml", "name = \n")),
      ("syn.toml", "not valid TOML")),
    C("scenario file", "lane id not in the map", lambda t: _scenario(t, lane=99999), ("bad.toml", "player.start.lane",
                                                                                        "99999")),
    C("scenario file", "start s beyond the lane's end", lambda t: _scenario(t, player="", lane=25, speed="10.0",
      rest="[[cars]]\nstart = { lane = 25, s = 5000.0 }"), ("bad.toml", "cars[0].start.s", "5000.0")),
    C("scenario file", "start speed 1e308", lambda t: _scenario(t, speed="1e308"), ("bad.toml", "speed", "1e+308")),
    C("scenario file", "physics_dt = 1e-300", lambda t: _scenario(t, top="physics_dt = 1e-300"),
      ("bad.toml", "physics_dt", "1e-300")),
    C("scenario file", "physics_dt = 0.003 (does not divide 0.1 s)", lambda t: _scenario(t, top="physics_dt = 0.003"),
      ("bad.toml", "physics_dt", "0.003")),
    C("scenario file", "pedestrian path at +-1e308", lambda t: _scenario(t, rest="[[pedestrians]]\nstart_time_s = 0.0\n"
      "path = [[-1e308, 0.0], [1e308, 0.0]]"), ("bad.toml", "path", "1e+308")),
    C("scenario file", "pedestrian path 50 km off the map", lambda t: _scenario(t, rest="[[pedestrians]]\nstart_time_s = 0.0"
      "\npath = [[50000.0, 0.0], [50010.0, 0.0]]"), ("bad.toml", "pedestrians[0].path[0]", "50000")),
    C("scenario file", "obstacle at x = 1e308", lambda t: _scenario(t, rest='[[obstacles]]\nkind = "cone"\nx = 1e308\n'
      "y = 0.0"), ("bad.toml", "Obstacle.x", "1e+308")),
    C("scenario file", "traffic light cycle of 0 s", lambda t: _scenario(t, rest="[[lights]]\nlight_id = 0\ngreen_s = 0.0\n"
      "amber_s = 0.0\nred_s = 0.0"), ("bad.toml", "cycle")),
    C("scenario file", "town_seed = -1", lambda t: _scenario(t, top="town_seed = -1", map="town"), ("bad.toml", "town_seed", "-1")),
    C("scenario file", "duration_s = 1e308", lambda t: _scenario(t, duration="1e308"), ("bad.toml", "duration_s", "1e+308")),
    C("scenario file", "unknown key", lambda t: _scenario(t, top="colour = 3"), ("bad.toml", "colour")),
    C("scenario file", "player.params.reaction_s = -1", lambda t: _scenario(t, player="params = { reaction_s = -1.0 }"),
      ("bad.toml", "reaction_s")),
    # ---- drive scripts (named by a scenario file's [player] script)
    C("drive script", "binary (non-UTF-8) drive script", lambda t: _scenario(t, script=b"\x80\x81\x82"),
      ("drive.toml", "UTF-8")),
    C("drive script", "set_speed 1e308", lambda t: _scenario(t, script=_events('t = 1.0\ndo = "set_speed"\nvalue = 1e308')),
      ("drive.toml", "events[0].value", "1e+308")),
    C("drive script", "brake_hard hold 1e308 s", lambda t: _scenario(t, script=_events('t = 1.0\ndo = "brake_hard"\n'
                                                                                       "value = 1e308")),
      ("drive.toml", "events[0].value", "1e+308")),
    C("drive script", "event at t = 1e9 s", lambda t: _scenario(t, script=_events('t = 1e9\ndo = "brake_hard"')),
      ("drive.toml", "events[0].t", "1000000000.0")),
    C("drive script", "recorded steer 1e308 rad", lambda t: _scenario(t, script=_recording("0.0, 1e308")),
      ("drive.toml", "steer[1]", "1e+308")),
    C("drive script", "recorded steer 50 rad", lambda t: _scenario(t, script=_recording("50.0, 0.0")),
      ("drive.toml", "steer[0]", "50.0")),
    C("drive script", "recorded steer -50 rad", lambda t: _scenario(t, script=_recording("0.0, -50.0")),
      ("drive.toml", "steer[1]", "-50.0")),
    C("drive script", "recording rate_hz 1e308", lambda t: _scenario(t, script=_recording("0.0, 0.0", "1e308")),
      ("drive.toml", "rate_hz", "1e+308")),
    C("drive script", "script file missing", lambda t: _scenario(t, player='script = "gone.toml"'),
      ("bad.toml", "player.script", "gone.toml")),
]


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ⏎ ")


def table() -> str:
    """The markdown table of every case and its outcome (runs them all, each in a fresh temporary folder)."""
    rows = ["| # | class | malformed input | exit | one-line message |", "|---|---|---|---|---|"]
    for i, case in enumerate(CASES, 1):
        with tempfile.TemporaryDirectory() as d:
            out = run_case(case, Path(d))
        msg = out.message.replace(d, "TMP").replace(str(ROOT), "REPO")
        msg = msg if len(msg) <= 400 else msg[:400] + " [...]"
        rows.append(f"| {i} | {case.kind} | {_cell(case.what)} | {out.code} | `{_cell(msg)}` |")
    return "\n".join(rows) + "\n"


HEADER = """# Malformed inputs and the messages they get

Generated by `python -m tests.experiments.malformed_cases` (the cases live in
`tests/experiments/malformed_cases.py`; `tests/experiments/test_bad_input.py` asserts each one: exit status,
one line, the named flag or file and value, no traceback). Exit 2 is a refused input, 0 a recovered one.
Scenario files and drive scripts are read by `sim.scenario.load_scenario` (no command reads them yet); the
others go through `trajpred` (`experiments.cli.main`). TMP is the case's temporary folder, REPO the clone.
Ctrl-C anywhere prints `trajpred <command>: interrupted; kept what finished in <out>` and exits 130
(`test_ctrl_c_during_collect_is_one_line_and_keeps_finished_episodes`).
An environment without GL for rendering is one line too, exit 2: a `MUJOCO_GL` mujoco does not accept gives
`trajpred: error: MUJOCO_GL='nonsense' is not a GL backend; expected one of egl, osmesa, glfw, or unset (chosen
automatically)` before mujoco is imported, and a context that cannot open (glfw without a display, a missing libEGL or
libOSMesa) `trajpred drive: error: cannot open an offscreen GL context with MUJOCO_GL=glfw (from MUJOCO_GL): <the
backend's reason>; expected MUJOCO_GL=egl (libegl1, libgl1-mesa-dri), osmesa (libosmesa6) or glfw (a display)`
(`test_an_environment_without_gl_is_one_line_naming_mujoco_gl`).

"""


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    text = HEADER + table()
    dest = ROOT / "docs" / "malformed_inputs.md"
    from experiments.io import atomic_write_text

    atomic_write_text(dest, text)
    print(f"{len(CASES)} cases written to {dest}", file=sys.stderr)
