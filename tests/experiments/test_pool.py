"""The job backends: local processes and Ray give the same results and the same files (Ray tests skip without ray)."""

import os
import signal

import numpy as np
import pytest

from experiments.pool import check_backend, run_jobs


def square(job: tuple) -> int:
    return job[1] * job[1]


def test_local_backend_keys_results_by_job_name():
    jobs = [(f"j{i}", i) for i in range(5)]
    assert run_jobs(jobs, square, workers=1, progress=False) == {f"j{i}": i * i for i in range(5)}


def sigint_is_ignored(job: tuple) -> bool:
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_local_workers_ignore_ctrl_c_from_birth_and_the_parent_does_not():
    # a terminal's Ctrl-C reaches every process of the group: a worker still importing would print a traceback
    jobs = [(f"j{i}", i) for i in range(3)]
    assert run_jobs(jobs, sigint_is_ignored, workers=2, progress=False) == {f"j{i}": True for i in range(3)}
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


@pytest.mark.parametrize("backend, address, words", [
    ("dask", None, ["--backend", "'dask'", "local", "ray"]),
    ("local", "auto", ["--address", "--backend ray"]),
    ("ray", "  ", ["--address", "Ray cluster address"]),
])
def test_bad_backend_arguments_are_named(backend, address, words):
    with pytest.raises(ValueError) as e:
        check_backend(backend, address)
    assert all(w in str(e.value) for w in words), str(e.value)


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _npz_arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_ray_jobs_equal_local_jobs(local_ray):
    jobs = [(f"j{i}", i) for i in range(7)]
    assert run_jobs(jobs, square, workers=2, progress=False, backend="ray") == run_jobs(jobs, square, 2, False)


def test_collect_on_ray_writes_the_same_episodes_as_local_processes(local_ray, tmp_path):
    from experiments.collect import collect, episode_path

    a = collect(3, 2, tmp_path / "local", seconds=2, progress=False)
    b = collect(3, 2, tmp_path / "ray", seconds=2, progress=False, backend="ray")
    assert a["labels"] == b["labels"] and b["ran_now"] == 3
    for i in range(3):
        x, y = _npz_arrays(episode_path(tmp_path / "local", i)), _npz_arrays(episode_path(tmp_path / "ray", i))
        assert sorted(x) == sorted(y) and all(x[k].dtype == y[k].dtype and x[k].tobytes() == y[k].tobytes() for k in x)
        assert episode_path(tmp_path / "local", i).read_bytes() == episode_path(tmp_path / "ray", i).read_bytes()


def test_reproduce_on_ray_writes_the_same_predictions(local_ray, tmp_path):
    from experiments import reproduce as rp

    cfg = rp.ReproduceConfig(quick=True, n_towns=2, town_seconds=9.0, cases=(), methods=("ours", "cv"),
                             image_size=(160, 120))
    rp.reproduce(tmp_path / "local", workers=2, config=cfg, progress=False)
    rp.reproduce(tmp_path / "ray", workers=2, config=cfg, progress=False, backend="ray")
    local = (tmp_path / "local" / "predictions.csv").read_bytes()
    assert local.count(b"\n") > 10
    assert (tmp_path / "ray" / "predictions.csv").read_bytes() == local


def test_evaluate_real_on_processes_and_ray_writes_the_same_files(local_ray, tmp_path):
    from experiments.real import SHIPPED_POLICY_NET, default_predictors, evaluate_real, shipped_files
    from sim.commonroad import VEHICLE_TYPES, load_commonroad

    files = shipped_files()[:2]
    agents = {}
    for f in files:  # three vehicles per file keep it short; the others stay in the scene as obstacles
        sc = load_commonroad(f)
        agents[sc.benchmark_id] = sorted(tr.obstacle_id for tr in sc.tracks if tr.kind in VEHICLE_TYPES)[:3]
    preds = default_predictors(policy_net=SHIPPED_POLICY_NET, methods=["cv", "ours"])
    runs = {"here": {}, "local": {"workers": 2}, "ray": {"workers": 2, "backend": "ray"}}
    for name, kw in runs.items():
        evaluate_real(files, tmp_path / name, predictors=preds, agents=agents, **kw)
    here = (tmp_path / "here" / "predictions.csv").read_bytes()
    assert here.count(b"\n") > 10
    for name in ("local", "ray"):
        for f in ("predictions.csv", "predictions_multi.csv", "results.json"):
            assert (tmp_path / name / f).read_bytes() == (tmp_path / "here" / f).read_bytes(), (name, f)


def test_an_unreachable_cluster_is_one_line_naming_the_address():
    pytest.importorskip("ray")
    import socket

    from experiments.pool import imap_jobs

    with socket.socket() as s:  # a free port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ValueError) as e:
        list(imap_jobs([("a", 1)], square, backend="ray", address=f"127.0.0.1:{port}"))
    assert f"127.0.0.1:{port}" in str(e.value) and "--address" in str(e.value) and "\n" not in str(e.value)
