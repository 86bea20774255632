"""The reproduce episode cache: a data format (npz + JSON), validated on load; nothing is unpickled."""

import pickle

import numpy as np
import pytest

from experiments import episode_cache as ec
from predictor.evaluation import EpisodeLog
from sim.types import LightPhase


def _log(case: str = "curved_road") -> EpisodeLog:
    log = EpisodeLog(case=case, elapsed_s=1.25)
    rng = np.random.default_rng(0)
    for f in range(30):
        log.tracks.setdefault(0, {})[f] = tuple(float(v) for v in rng.normal(size=6))
        log.tracks.setdefault(101, {})[f + 2] = tuple(float(v) for v in rng.normal(size=6))
        log.lights[f] = (LightPhase.GREEN, LightPhase.RED)
        log.preds.append(("ours", f, 0, rng.normal(size=(40, 2))))
        log.preds.append(("cv", f, 101, rng.normal(size=(40, 2))))
    log.timings = [[1.0, 2.0, 3.0, 0.5, 6.5], [1.1, 2.1, 3.1, 0.4, 6.7]]
    log.warnings = [(12, 0, 14.5), (13, 0, float("nan"))]
    log.observed = {0: {3, 4, 5}, 101: {7}}
    log.media = {"video": "cases/c/c.mp4", "frames": {4: (b"\xff\xd8jpeg", {"past": np.ones((3, 2)), "ours": np.zeros((0, 2))})},
                 "red_light": {"offences": [{"agent_id": 0, "frame": 20, "warning_lead_s": None, "warning_distance_m": 1.5}],
                               "stops": [{"agent_id": 2, "frame": 9, "warned": True}]},
                 "map_lines": [np.arange(6.0).reshape(3, 2)], "obstacles": (np.ones((4, 2)),)}
    return log


def test_round_trip_keeps_every_field(tmp_path):
    log = _log()
    path = ec.cache_path(tmp_path, "k1", log.case)
    ec.save_log(path, log, "k1")
    back = ec.load_log(path, "k1", log.case)
    assert [(m, f, a) for m, f, a, _ in back.preds] == [(m, f, a) for m, f, a, _ in log.preds]
    for (*_, p), (*_, q) in zip(back.preds, log.preds):
        np.testing.assert_array_equal(p, q)
    assert back.tracks == log.tracks and list(back.tracks) == list(log.tracks)
    assert back.lights == log.lights and back.observed == log.observed and back.timings == log.timings
    assert back.warnings[0] == log.warnings[0] and np.isnan(back.warnings[1][2])
    assert back.elapsed_s == log.elapsed_s and back.media["red_light"] == log.media["red_light"]
    jpg, uv = back.media["frames"][4]
    assert jpg == b"\xff\xd8jpeg" and set(uv) == {"past", "ours"} and uv["past"].shape == (3, 2)
    assert isinstance(back.media["obstacles"], tuple) and back.media["map_lines"][0].shape == (3, 2)


def test_foreign_key_or_case_is_refused(tmp_path):
    path = ec.cache_path(tmp_path, "k1", "curved_road")
    ec.save_log(path, _log(), "k1")
    with pytest.raises(ec.CacheError, match="key"):
        ec.load_log(path, "k2", "curved_road")
    with pytest.raises(ec.CacheError, match="case"):
        ec.load_log(path, "k1", "lane_change")


class _Payload:
    """Unpickling this creates the marker file: proof that the pickle ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.mark.parametrize("content", ["pickle", "empty", "garbage", "truncated"])
def test_bad_entries_are_recomputed_and_pickles_never_run(tmp_path, capsys, content):
    marker = tmp_path / "PWNED"
    path = ec.cache_path(tmp_path, "k1", "curved_road")
    path.parent.mkdir(parents=True)
    payload = pickle.dumps(_Payload(marker))
    path.with_suffix(".pkl").write_bytes(payload)  # where the old pickle cache lived
    if content == "pickle":
        path.write_bytes(payload)
    elif content == "empty":
        path.write_bytes(b"")
    elif content == "garbage":
        path.write_bytes(b"PK\x03\x04 not a zip at all")
    else:
        ec.save_log(path, _log(), "k1")
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    calls = []

    def run():
        calls.append(1)
        return _log()

    log = ec.cached_or_run(path, "k1", "curved_road", run)
    assert not marker.exists()
    assert calls == [1] and log.case == "curved_road"
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "recomputing" in err[0] and str(path) in err[0]
    # the recomputed entry replaced the bad one and is used next time
    assert ec.cached_or_run(path, "k1", "curved_road", run).preds[0][0] == "ours" and calls == [1]
    assert not marker.exists()
