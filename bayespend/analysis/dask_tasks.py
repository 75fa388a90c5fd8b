"""Many independent, seeded, stored tasks on Dask distributed: the engine of the calibration studies.

Both calibrations (:mod:`bayespend.analysis.sbc`, :mod:`bayespend.analysis.diagnosis_power`)
and the command line's frequency sweeps run thousands of independent tasks;
:func:`map_tasks` is the package's one engine for them (no process pool of its
own): a ``LocalCluster`` of one single-threaded process per core by default
(:func:`dask_client`), or an existing cluster by its scheduler address.  Every
task carries its own seed, derived from the base seed and the task's key
(:func:`task_seed`), so the numbers depend on the seeds, not on the number of
workers or the order in which tasks finish; every finished task is stored as
one small JSON file (:class:`TaskStore`), so a rerun after an interruption
skips it.

Its own module because it knows nothing of what the tasks compute: running,
seeding and storing them is one concept, the studies built on it are others.
Dask (``distributed``) and tqdm are imported only when tasks run, so that
``import bayespend`` does not load them.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import write_json

__all__ = [
    "MapResult",
    "TaskStore",
    "dask_client",
    "map_tasks",
    "task_seed",
]


def task_seed(base: int, key: str) -> int:
    """The seed of task ``key`` in a study seeded with ``base``.

    ``numpy.random.SeedSequence`` of the base seed and the sha256 of the key:
    a task's numbers depend on its key alone, so adding tasks to a study
    (another magnitude, another effect) changes none of the others, and no
    worker count or completion order enters.

    Returns
    -------
    int
        In [0, 2**64).
    """
    if isinstance(base, bool) or not isinstance(base, (int, np.integer)) or base < 0:
        raise ValueError(f"the base seed must be a non-negative integer, got {base!r}")
    words = np.frombuffer(hashlib.sha256(str(key).encode()).digest()[:16], dtype=np.uint32)
    state = np.random.SeedSequence([int(base), *(int(w) for w in words)]).generate_state(2)
    return int(state[0]) << 32 | int(state[1])


def _canonical(payload) -> str:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"))


class TaskStore:
    """Finished tasks, one small JSON file each, in a folder.

    A file holds the task's key, its payload (the inputs), its result and
    how long it took; it is written atomically
    (:func:`bayespend._io.atomic_write`), so a kill leaves either the
    whole file or none.  A stored task is reused only for the same payload:
    a folder holding the same key with other inputs is refused.

    Parameters
    ----------
    folder : path-like
        Created if missing.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The file of task ``key``: the key made file-safe, and a hash that keeps keys apart."""
        safe = re.sub(r"[^A-Za-z0-9._=@+-]+", "_", str(key))[:80]
        digest = hashlib.sha256(str(key).encode()).hexdigest()[:10]
        return self.folder / f"{safe}-{digest}.json"

    def load(self, key: str, payload) -> tuple[bool, object]:
        """``(True, result)`` when task ``key`` is stored with this payload, else ``(False, None)``.

        Raises
        ------
        ValueError
            The task is stored with another payload.
        """
        path = self.path(key)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            return False, None
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: unreadable task file ({exc}); remove it to rerun the task") from None
        if data.get("key") != key or _canonical(data.get("payload")) != _canonical(payload):
            raise ValueError(f"{path} holds task {data.get('key')!r} with other inputs than this "
                             "run's; use another output folder, or remove the stored tasks")
        return True, data["result"]

    def save(self, key: str, payload, result, *, seconds: float) -> Path:
        """Store a finished task."""
        path = self.path(key)
        write_json(path, {"key": key, "payload": payload, "result": result,
                          "seconds": float(seconds), "finished": time.time()})
        return path

    def __len__(self):
        return sum(1 for _ in self.folder.glob("*.json"))


@dataclass
class MapResult:
    """What :func:`map_tasks` did.

    Attributes
    ----------
    results : dict
        Key -> result, in the order of the tasks.
    ran, reused : list of str
        Keys of the tasks run now, and of those read from the store.
    seconds : dict
        Key -> time the task took in its worker (stored tasks included).
    """

    results: dict
    ran: list = field(default_factory=list)
    reused: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)


def _timed(func, payload):
    """Run one task in a worker; its result and the seconds it took."""
    from ..simulation.simulate import set_batch_threads

    # One thread per task: the worker processes share the cores already.
    set_batch_threads(1)
    clock = time.perf_counter()
    with warnings.catch_warnings():
        # Short-chain and convergence warnings of single tasks are recorded in
        # their results; thousands of them on the workers' stderr say nothing.
        warnings.simplefilter("ignore")
        result = func(payload)
    return result, time.perf_counter() - clock


@contextmanager
def dask_client(scheduler=None, *, n_workers=None):
    """A Dask client: on an existing cluster, or on a new ``LocalCluster``.

    Parameters
    ----------
    scheduler : str, distributed.Client, distributed cluster, or None
        A scheduler address (``"tcp://host:8786"``), a client (used as it is,
        not closed), a cluster object, or None for a ``LocalCluster`` of
        ``n_workers`` processes with one thread each: the compiled simulator
        holds the GIL, so threads in one process would run one at a time.
        Tasks of :func:`map_tasks` run numba single-threaded (its thread
        pool would compete with the other workers for the cores).
    n_workers : int, optional
        Workers of the local cluster; every core by default.

    Yields
    ------
    distributed.Client
    """
    import logging

    from distributed import Client, LocalCluster

    if isinstance(scheduler, Client):
        yield scheduler
        return
    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    n_workers = (os.cpu_count() or 1) if n_workers is None else int(n_workers)
    if n_workers < 1:
        raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")
    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def map_tasks(func, tasks, *, scheduler=None, store=None, progress=True, n_workers=None,
              desc="tasks", stored_only=False) -> MapResult:
    """Run ``func`` on every task on Dask distributed, skipping those already stored.

    Parameters
    ----------
    func : callable
        ``func(payload) -> result``, picklable (a module-level function);
        with a ``store`` the payloads and results must be JSON-serialisable.
        Each task should carry its own seed (:func:`task_seed`) so that its
        result does not depend on where or when it runs.
    tasks : mapping of str to object
        Task key -> payload.
    scheduler : str, distributed.Client, cluster or None
        Where to run (see :func:`dask_client`); a new ``LocalCluster`` on
        every core by default.  No cluster is started when every task is
        stored.
    store : TaskStore or path-like, optional
        Where finished tasks are kept; each result is written as soon as it
        arrives, so an interrupted run loses only the tasks in flight.
    progress : bool
        A tqdm progress bar on stderr.
    n_workers : int, optional
        Workers of the local cluster.
    desc : str
        Label of the progress bar.
    stored_only : bool
        Run nothing: return the tasks found in ``store`` (the finished part
        of a study still running, or stopped).

    Returns
    -------
    MapResult
        With ``stored_only``, ``results`` holds the stored tasks only.

    Raises
    ------
    Exception
        The first task that failed, after the others were cancelled (the
        finished ones are stored).
    """
    from tqdm import tqdm

    tasks = dict(tasks)
    if store is not None and not isinstance(store, TaskStore):
        store = TaskStore(store)
    results, seconds, reused = {}, {}, []
    if store is not None:
        for key, payload in tasks.items():
            found, result = store.load(key, payload)
            if found:
                results[key] = result
                reused.append(key)
    if stored_only:
        if store is None:
            raise ValueError("stored_only needs a store")
        return MapResult(results=results, reused=reused)
    todo = [key for key in tasks if key not in results]
    ran = []
    bar = tqdm(total=len(tasks), initial=len(reused), desc=desc, unit="task",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        if todo:
            from distributed import as_completed

            with dask_client(scheduler, n_workers=n_workers) as client:
                futures = {client.submit(_timed, func, tasks[key], pure=False): key for key in todo}
                try:
                    for future in as_completed(futures):
                        key = futures[future]
                        result, took = future.result()
                        if store is not None:
                            store.save(key, tasks[key], result, seconds=took)
                        results[key] = result
                        seconds[key] = took
                        ran.append(key)
                        bar.update(1)
                finally:
                    pending = [f for f in futures if not f.done()]
                    if pending:
                        client.cancel(pending)
    finally:
        bar.close()
    return MapResult(results={key: results[key] for key in tasks}, ran=ran, reused=reused,
                     seconds=seconds)

