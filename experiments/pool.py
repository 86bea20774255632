"""Run independent jobs in this process, in local worker processes (spawned, so each starts clean) or on Ray.

Backends behind one interface (`imap_jobs`, `run_jobs`):

- ``local``: ``workers`` spawned processes on this machine (one: in this process);
- ``ray``: Ray tasks (one CPU each, at most ``workers`` in flight) on a local Ray instance of ``workers``
  CPUs, or on an existing cluster given by ``address``. Each job is computed on its own from its
  arguments, so the results (and the files a job writes) do not depend on the backend or on ``workers``.
  On a cluster, the job function must import on every node (trajpred installed there), and paths a job
  reads or writes (checkpoints, the output folder) must be visible to every node.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence

BACKENDS = ("local", "ray")
RAY_HINT = "pip install -e '.[ray]'"


def check_backend(backend: str, address: str | None = None) -> None:
    """ValueError unless `backend` is known (ray: importable) and `address` is only given with the ray backend."""
    if backend not in BACKENDS:
        raise ValueError(f"--backend = {backend!r}; expected one of {list(BACKENDS)}")
    if address is not None and backend != "ray":
        raise ValueError(f"--address = {address!r} is for --backend ray; got --backend {backend}")
    if address is not None and not (isinstance(address, str) and address.strip()):
        raise ValueError(f"--address = {address!r}; expected a Ray cluster address such as 'auto' or 'host:6379'")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError(f"--backend ray: ray is not installed; install the optional extra ({RAY_HINT})") from None
        if address is not None:
            _check_reachable(address)


def _ray(workers: int, address: str | None):
    """The ray module, initialised (a local instance of `workers` CPUs, or the cluster at `address`), and whether
    this call started it (then the caller shuts it down)."""
    import ray

    if ray.is_initialized():
        return ray, False
    try:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        where = f"--address {address!r}" if address else "a local instance"
        raise ValueError(f"--backend ray: cannot start or reach Ray ({where}): {exc}") from None
    return ray, True


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """ValueError unless a host:port address (not 'auto' or a ray:// client URL) accepts a TCP connection: Ray
    itself retries an unreachable cluster for minutes."""
    import socket

    host, sep, port = address.rpartition(":")
    if not sep or "://" in address or not port.isdigit():
        return
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ValueError(f"--address = {address!r}: no Ray cluster answers there ({exc}); expected the head node's "
                         "host:port (`ray start --head` prints it) or 'auto'") from None


def _call(fn: Callable, job: tuple):
    """The Ray task: `fn(job)` (`fn` travels by its module path)."""
    return fn(job)


def _paired(item: tuple[Callable, tuple]) -> tuple:
    """A local worker's task: (job, fn(job))."""
    fn, job = item
    return job, fn(job)


def _ray_jobs(jobs: Sequence[tuple], fn: Callable, workers: int, address: str | None) -> Iterator[tuple]:
    ray, started = _ray(workers, address)
    task = ray.remote(num_cpus=1, max_retries=0)(_call)
    pending: dict = {}
    todo = list(jobs)
    try:
        while todo or pending:
            while todo and len(pending) < workers:
                j = todo.pop(0)
                pending[task.remote(fn, j)] = j
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                yield pending.pop(ref), ray.get(ref)
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _spawn_pool(workers: int):
    """A pool of `workers` spawned processes that ignore Ctrl-C from birth: a terminal's SIGINT reaches the whole
    process group, and a worker still importing its modules would print a KeyboardInterrupt traceback; the parent
    alone handles it (leaving the pool terminates the workers). SIG_IGN is inherited through fork and exec, and
    Python leaves an ignored SIGINT ignored at start-up."""
    import multiprocessing as mp
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return mp.get_context("spawn").Pool(workers)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return mp.get_context("spawn").Pool(workers)
    finally:
        signal.signal(signal.SIGINT, previous)


def imap_jobs(jobs: Sequence[tuple], fn: Callable, workers: int = 1, backend: str = "local",
              address: str | None = None) -> Iterator[tuple]:
    """(job, fn(job)) of every job, in the order they finish.

    Args:
        jobs: the jobs (tuples; `fn` must be importable by module path for workers > 1 or ray).
        fn: the job function.
        workers: local processes, or Ray tasks in flight.
        backend: "local" or "ray".
        address: an existing Ray cluster (ray only); None starts a local instance of `workers` CPUs.
    """
    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers = {workers!r}; expected an integer >= 1")
    check_backend(backend, address)
    if backend == "ray":
        yield from _ray_jobs(jobs, fn, int(workers), address)
    elif workers > 1 and len(jobs) > 1:
        with _spawn_pool(min(workers, len(jobs))) as pool:
            yield from pool.imap_unordered(_paired, [(fn, j) for j in jobs])  # leaving terminates the workers
    else:
        for j in jobs:
            yield j, fn(j)


def run_jobs(jobs: Sequence[tuple], fn: Callable, workers: int = 1, progress: bool = True,
             desc: str = "jobs", unit: str = "job", backend: str = "local", address: str | None = None) -> dict:
    """`fn(job)` of every job, keyed by `job[0]`, with a progress bar (see `imap_jobs` for the backends).

    The results do not depend on `workers` or `backend`: each job is computed on its own.
    """
    from tqdm import tqdm

    out: dict = {}
    bar = tqdm(total=len(jobs), desc=desc, unit=unit, disable=not progress)
    try:
        for job, res in imap_jobs(jobs, fn, workers, backend, address):
            out[job[0]] = res
            bar.set_postfix_str(str(job[0]))
            bar.update()
    finally:
        bar.close()
    return out


def add_backend_args(parser) -> None:
    """Add --backend and --address (the Ray cluster) to a subcommand's argparse parser."""
    parser.add_argument("--backend", default="local", choices=BACKENDS,
                        help="where jobs run: local processes (default) or Ray; results do not depend on it")
    parser.add_argument("--address", default=None,
                        help="an existing Ray cluster ('auto' or host:port; --backend ray; default: start a local "
                             "instance of --workers CPUs)")
