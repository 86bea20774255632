"""Run independent jobs in worker processes (spawned, so each starts clean) or in this one, with a progress bar."""

from __future__ import annotations

from collections.abc import Callable, Sequence


def run_jobs(jobs: Sequence[tuple], fn: Callable, workers: int = 1, progress: bool = True,
             desc: str = "jobs", unit: str = "job") -> dict:
    """`fn(job)` of every job, keyed by `job[0]`; with workers > 1 in a process pool (`fn` must be importable).

    The results do not depend on `workers`: each job is computed on its own.
    """
    from tqdm import tqdm

    if isinstance(workers, bool) or int(workers) != workers or workers < 1:
        raise ValueError(f"workers = {workers!r}; expected an integer >= 1")
    out: dict = {}
    bar = tqdm(total=len(jobs), desc=desc, unit=unit, disable=not progress)
    try:
        if workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                futs = {pool.submit(fn, j): j[0] for j in jobs}
                for fut in as_completed(futs):
                    out[futs[fut]] = fut.result()
                    bar.set_postfix_str(str(futs[fut]))
                    bar.update()
        else:
            for j in jobs:
                bar.set_postfix_str(str(j[0]))
                out[j[0]] = fn(j)
                bar.update()
    finally:
        bar.close()
    return out
