"""`trajpred teleop`: drive the player by keyboard in MuJoCo's interactive viewer while the observer predicts live.

Three layers, so all but the window runs (and is tested) headless:

- `KeyboardDriver` (pure): key events -> the player's steer/pedal command of each 0.1 s frame, with the
  scripted driver's limits: steering within the wheel lock (`CarParams.max_steer`) through the same
  first-order hands-on-the-wheel lag (`HumanParams.steer_lag_s`), pedal in [-1, 1].
- `TeleopSession`: the scenario's episode stepped frame by frame with that command overriding the player's
  driver, the online predictor live (`experiments.live.LiveRun`, as `drive` and `reproduce` run it), every
  command kept; `save()` writes the session as a 10 Hz wheel recording (`sim.script_spec` TOML) that
  `trajpred drive SCENARIO --script recording.toml` replays bit-identically (same tracks.csv), plus
  tracks.csv, predictions.csv and summary.json.
- `run_viewer`: `mujoco.viewer.launch_passive` with a key callback feeding the session, the predictions
  drawn into the viewer's user scene, stepped in real time. It needs a display.

Keys (the viewer passes key presses and auto-repeats, no releases, so each press is a step):
Up / W throttle +0.2 (from braking: to 0 first), Down / S brake -0.25 (from throttle: to 0 first),
Left / A steer +0.05 rad, Right / D steer -0.05 rad, Space centre the wheel and release the pedal,
Backspace or Q end the session. Letters also toggle the viewer's own render flags (W wireframe, ...).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import threading
import time
from pathlib import Path

import numpy as np

from sim.types import FRAME_DT, PLAYER_ID

# GLFW key codes (what mujoco.viewer passes to key_callback)
KEY_SPACE, KEY_BACKSPACE = 32, 259
KEY_RIGHT, KEY_LEFT, KEY_DOWN, KEY_UP = 262, 263, 264, 265
KEY_A, KEY_D, KEY_Q, KEY_S, KEY_W = 65, 68, 81, 83, 87
STEER_STEP = 0.05  # [rad] per key press
THROTTLE_STEP, BRAKE_STEP = 0.2, 0.25  # [-] pedal per key press
PATH_Z = 0.1  # [m] height of the paths drawn in the viewer (on the road, under the car bodies)


class KeyboardDriver:
    """Key events -> the player's `Command` per frame (pure: no window, no clock).

    Args:
        steer_lag_s: first-order lag of the wheel [s] (the scripted driver's `HumanParams.steer_lag_s`).
        max_steer: wheel lock [rad] (`CarParams.max_steer`).
    """

    def __init__(self, steer_lag_s: float = 0.2, max_steer: float | None = None) -> None:
        from sim.car import CarParams

        if not (math.isfinite(steer_lag_s) and steer_lag_s >= 0):
            raise ValueError(f"KeyboardDriver.steer_lag_s = {steer_lag_s!r}; expected >= 0 [s]")
        self.max_steer = CarParams().max_steer if max_steer is None else float(max_steer)
        self.steer_lag_s = float(steer_lag_s)
        self.steer_target, self.steer, self.pedal = 0.0, 0.0, 0.0
        self.quit = False

    def key(self, keycode: int) -> bool:
        """Apply one key press (or auto-repeat); returns whether the key means something here."""
        if keycode in (KEY_UP, KEY_W):
            self.pedal = min(max(self.pedal, 0.0) + THROTTLE_STEP, 1.0)
        elif keycode in (KEY_DOWN, KEY_S):
            self.pedal = max(min(self.pedal, 0.0) - BRAKE_STEP, -1.0)
        elif keycode in (KEY_LEFT, KEY_A):
            self.steer_target = min(self.steer_target + STEER_STEP, self.max_steer)
        elif keycode in (KEY_RIGHT, KEY_D):
            self.steer_target = max(self.steer_target - STEER_STEP, -self.max_steer)
        elif keycode == KEY_SPACE:
            self.steer_target, self.pedal = 0.0, 0.0
        elif keycode in (KEY_BACKSPACE, KEY_Q):
            self.quit = True
        else:
            return False
        return True

    def command(self):
        """The command of the next frame: the wheel moves towards its target through the lag, within the lock."""
        from sim.types import Command

        k = FRAME_DT / (self.steer_lag_s + FRAME_DT)
        self.steer += k * (self.steer_target - self.steer)
        self.steer = min(max(self.steer, -self.max_steer), self.max_steer)
        return Command(steer=float(self.steer), pedal=float(self.pedal))


class TeleopSession:
    """A scenario stepped by hand: the player's command from a `KeyboardDriver`, the observer predicting live.

    Key events may come from another thread (the viewer's): `key_callback` only queues them; `step()`
    applies the queued keys, then advances one frame.

    Args:
        scenario: the `sim.scenario.Scenario` to drive (its duration is the session's limit).
        methods: predictors run live ("ours" first); () for none.
    """

    def __init__(self, scenario, methods: tuple[str, ...] = ("ours",)) -> None:
        from controllers.build import scenario_episode
        from experiments.live import LiveRun
        from predictor.evaluation import EpisodeLog

        self.scenario = scenario
        self.episode = scenario_episode(scenario)
        self.driver = KeyboardDriver(scenario.player_params.steer_lag_s)
        self.keys: queue.SimpleQueue[int] = queue.SimpleQueue()
        self.snapshots = [self.episode.snapshot]
        self.steer: list[float] = []
        self.pedal: list[float] = []
        self.reason = "duration"
        self.predictions: dict = {}
        self.log = EpisodeLog(case=scenario.name)
        self.live = None
        if methods:
            from experiments.drive import _method_list, shipped_predictors

            self.methods = _method_list(methods)
            self.live = LiveRun(self.log, shipped_predictors(self.methods), seed=scenario.seed, media=self._keep)
            self.live(self.episode.snapshot, self.episode.world)
        else:
            self.methods = ()

    def _keep(self, snapshot, world, predictions) -> None:
        self.predictions = predictions

    def key_callback(self, keycode: int) -> None:
        """The viewer's key callback: queue the key for the next frame (thread-safe)."""
        self.keys.put(int(keycode))

    @property
    def done(self) -> bool:
        """Whether the session is over (quit key, the scenario's duration, a physics divergence, Ctrl-C)."""
        return self.driver.quit or self.reason != "duration" or len(self.steer) >= self.scenario.frames

    def step(self):
        """Apply the queued keys, step one frame with the keyboard's command, predict; returns the snapshot."""
        from sim.world import Divergence

        while not self.keys.empty():
            self.driver.key(self.keys.get())
        if self.done:
            return self.episode.snapshot
        cmd = self.driver.command()
        try:
            snap, _ = self.episode.step({PLAYER_ID: cmd})
        except Divergence as exc:
            self.reason = f"divergence: {exc.reason}"
            return self.episode.snapshot
        self.steer.append(cmd.steer)
        self.pedal.append(cmd.pedal)
        self.snapshots.append(snap)
        if self.live is not None:
            self.live(snap, self.episode.world)
        return snap

    def recording_text(self) -> str:
        """The session as a 10 Hz wheel recording (drive-script TOML)."""
        from sim.script_spec import recording_toml

        head = (f"# A keyboard teleop session of scenario {self.scenario.name!r} (seed {self.scenario.seed}), "
                f"{len(self.steer)} frames.\n# Replay: trajpred drive SCENARIO --script THIS_FILE --out DIR\n")
        return head + recording_toml(self.steer, self.pedal, 1.0 / FRAME_DT)

    def save(self, out_dir: str | Path) -> list[Path]:
        """Write recording.toml, tracks.csv, predictions.csv (with predictors) and summary.json; returns the paths."""
        from experiments.io import atomic_write_text
        from predictor.evaluation import csv_rows, csv_text
        from sim.recording import tracks_csv

        if not self.steer:
            raise ValueError("teleop: the session has no frames; nothing to save")
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files = [atomic_write_text(out / "recording.toml", self.recording_text()),
                 atomic_write_text(out / "tracks.csv", tracks_csv(self.snapshots))]
        if self.live is not None:
            self.live.finish()
            files.append(atomic_write_text(out / "predictions.csv",
                                           csv_text((), header=True) + csv_rows(self.log, self.methods)))
        summary = {"scenario": self.scenario.name, "seed": self.scenario.seed, "frames": len(self.snapshots),
                   "reason": self.reason, "methods": list(self.methods),
                   "red_light_warnings": len(self.live.online.warnings) if self.live and self.live.online else 0,
                   "files": sorted(p.name for p in files) + ["summary.json"]}
        files.append(atomic_write_text(out / "summary.json", json.dumps(summary, indent=2, sort_keys=True) + "\n"))
        return files


KEY_HELP = ("Up/W throttle, Down/S brake, Left/A Right/D steer\nSpace centre + release, Backspace/Q end",)


def hud_lines(session: TeleopSession) -> tuple[str, str]:
    """The viewer's status text (labels, values): time, the player's speed, wheel and pedal, ours' most
    likely policy of the player and any red-light warning."""
    from sim.types import Policy

    snap, kd = session.episode.snapshot, session.driver
    me = next((a for a in snap.agents if a.agent_id == PLAYER_ID), None)
    labels = ["time", "speed", "steer", "pedal"]
    values = [f"{snap.time_s:.1f} s", f"{me.speed:.1f} m/s" if me else "-", f"{kd.steer:+.3f} rad", f"{kd.pedal:+.2f}"]
    ours = session.predictions.get(PLAYER_ID, {}).get("ours")
    if ours is not None and ours.policy_probs is not None:
        k = int(np.argmax(ours.policy_probs))
        labels.append("ours")
        values.append(f"{Policy(k).name} {ours.policy_probs[k]:.2f}")
    online = session.live.online if session.live is not None else None
    warn = sorted({w.agent_id for w in online.last_warnings}) if online is not None else []
    if warn:
        labels.append("WARNING")
        values.append("red light: car " + ", ".join(map(str, warn)))
    if session.done:
        labels.append("session")
        values.append(f"over ({session.reason}); close the window")
    return "\n".join(labels), "\n".join(values)


def has_display() -> bool:
    """Whether a window can be opened (an X11 or Wayland display is set)."""
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def draw_predictions(scn, session, max_geoms: int | None = None) -> int:
    """Fill a viewer's user scene with the past (orange) and the predicted paths (per method colour, ours'
    modes by probability) of every predicted vehicle as thin capsules; returns the geoms used."""
    import mujoco

    from experiments.drive_media import path_colour, prediction_paths

    cap = scn.maxgeom if max_geoms is None else min(max_geoms, scn.maxgeom)
    f = session.episode.snapshot.frame
    paths = []
    for aid in session.predictions:
        tr = session.log.tracks.get(aid, {})
        past = np.array([tr[k][:2] for k in range(f - 39, f + 1) if k in tr]).reshape(-1, 2)
        paths.append(("past", past, 1.0))
    paths += [(m, pts, a) for _, m, pts, a in prediction_paths(session.predictions)]
    n = 0
    for m, pts, alpha in paths:
        rgba = np.array([*np.array(path_colour(m)) / 255.0, alpha], dtype=np.float32)
        radius = 0.05 if m == "past" or m.endswith("_mode") else 0.09  # [m] thin past and modes, bold top-1
        for p0, p1 in zip(pts[:-1:2], pts[2::2]):  # every other point: half the geoms, the same path
            if n >= cap:
                scn.ngeom = n
                return n
            g = scn.geoms[n]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.zeros(9), rgba)
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, np.r_[p0, PATH_Z], np.r_[p1, PATH_Z])
            n += 1
    scn.ngeom = n
    return n


def run_viewer(session: TeleopSession, out_dir: str | Path, realtime: float = 1.0) -> list[Path]:
    """Open the passive viewer, drive in real time until the window closes or the session ends, then save."""
    import mujoco
    import mujoco.viewer

    if not has_display():
        raise RuntimeError("no display")
    world = session.episode.world
    before = set(threading.enumerate())
    with mujoco.viewer.launch_passive(world.model, world.data, key_callback=session.key_callback,
                                      show_left_ui=False, show_right_ui=False) as viewer:
        ui_threads = set(threading.enumerate()) - before  # the viewer's render thread
        chase = world.layout.chase_cameras
        if chase:
            viewer.cam.type, viewer.cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, chase[0]
        else:
            viewer.cam.type, viewer.cam.trackbodyid = mujoco.mjtCamera.mjCAMERA_TRACKING, int(world.layout.body[0])
        t_next = time.perf_counter()
        try:
            while viewer.is_running() and not session.done:
                session.step()
                with viewer.lock():
                    draw_predictions(viewer.user_scn, session)
                viewer.set_texts([(None, mujoco.mjtGridPos.mjGRID_TOPLEFT, *hud_lines(session)),
                                  (None, mujoco.mjtGridPos.mjGRID_BOTTOMLEFT, "keys", KEY_HELP[0])])
                viewer.sync()
                t_next += FRAME_DT / realtime
                time.sleep(max(0.0, t_next - time.perf_counter()))
        except KeyboardInterrupt:  # Ctrl-C in the terminal ends the session like the quit key: it is saved
            session.reason = "interrupted"
    for th in ui_threads:  # let the window and its GL context go before the interpreter exits
        th.join(timeout=10.0)
    return session.save(out_dir)


def teleop(scenario_name: str | None, out_dir: str | Path, seconds: float | None = None, seed: int = 0,
           methods: tuple[str, ...] = ("ours",)) -> list[Path]:
    """`trajpred teleop`: drive `scenario_name` (a preset or scenario file; default curved_road) by keyboard."""
    from experiments.scenario_args import resolve_scenario
    from sim.scenario import with_duration

    if not has_display():
        raise ValueError("teleop needs a display (DISPLAY or WAYLAND_DISPLAY is not set); "
                         "drive headless with `trajpred drive NAME --script FILE.toml` instead")
    scenario = resolve_scenario(scenario_name or "curved_road", None, seed)
    scenario = with_duration(scenario, seconds if seconds is not None else max(scenario.duration_s, 300.0))
    return run_viewer(TeleopSession(scenario, methods), out_dir)


def _cmd(args: argparse.Namespace) -> int:
    from experiments.drive import parse_methods

    methods = parse_methods(args.methods, args.no_predict)
    files = teleop(args.scenario, args.out, args.seconds, args.seed, methods)
    rec = next(p for p in files if p.name == "recording.toml")
    print(f"trajpred teleop: wrote {', '.join(str(p) for p in files)}; replay: trajpred drive "
          f"{args.scenario or 'curved_road'} --script {rec} --out DIR")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the `teleop` subcommand."""
    p = sub.add_parser("teleop", help="drive the player by keyboard in the interactive viewer (needs a display); "
                       "saves a wheel recording that `drive --script` replays")
    p.add_argument("scenario", nargs="?", default=None, help="preset name or scenario TOML file (default curved_road)")
    p.add_argument("--out", required=True, help="output folder (recording.toml, tracks.csv, predictions.csv)")
    p.add_argument("--seconds", type=float, default=None, help="session limit [s] (default: 300 or the scenario's)")
    p.add_argument("--seed", type=int, default=0, help="scenario seed")
    p.add_argument("--methods", default="ours", help="predictors run live, comma-separated (default: ours)")
    p.add_argument("--no-predict", action="store_true", help="run no predictor")
    p.set_defaults(func=_cmd)
