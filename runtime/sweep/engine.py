"""The sweep engine: independent chains of work mapped over a Dask cluster.

Each item is one task on one worker (a campaign is a sequential chain: run m+1 needs run
m, so it never splits). By default the engine starts a local cluster of worker processes,
one thread each, as many as the machine has cores; given a scheduler's address it uses
that cluster as it is (how it was deployed, by hand, SSH, SLURM or Kubernetes, is the
user's). A worker that dies takes its task with it; the scheduler runs the task again on
another worker (up to distributed's `scheduler.allowed-failures`), and what the task wrote
before is what it resumes from. dask.distributed is the `idhil[sweep]` extra.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

from idhil.runtime.config.toml import ConfigError

log = logging.getLogger(__name__)

NO_DASK = "idhil sweep needs dask.distributed: pip install 'idhil[sweep]'"
CONNECT_TIMEOUT_S = 20.0  # [s] a scheduler that has not answered by then is not there
TICK_S = 1.0  # [s] how often a waiting map reports progress


class SweepError(ConfigError):
    """A sweep that cannot run as asked (no Dask, no scheduler at the address, a folder
    that holds another sweep); the message is the one line to print."""


@dataclass
class Done:
    """One item's outcome: its key, what its function returned (None when it failed in the
    engine itself), the engine's reason if so, the worker it ran on, its wall time [s]."""

    key: str
    value: Any
    error: str
    worker: str
    wall_s: float


def _call(fn: Callable[[Any], Any], item: Any) -> tuple[Any, str, float]:
    """What a worker runs: fn(item), with where and how long."""
    t0 = time.perf_counter()
    value = fn(item)
    return value, current_worker(), time.perf_counter() - t0


def current_worker() -> str:
    """The address of the Dask worker this runs in ("" outside one)."""
    try:
        from distributed import get_worker

        return str(get_worker().address)
    except (ImportError, ValueError):
        return ""


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


class Engine:
    """A Dask client on a local cluster (default) or on the cluster at `scheduler`."""

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        if scheduler and workers:
            raise SweepError("--workers sizes a local cluster; a cluster at --scheduler "
                             "has the workers it has")
        self.scheduler = scheduler
        self.n_workers = workers or cores()
        self._cluster: Any = None
        self.client: Any = None

    def __enter__(self) -> Engine:
        try:
            import distributed
        except ImportError:
            raise SweepError(NO_DASK) from None
        # distributed sets its loggers to INFO; here they say what our own would say.
        logging.getLogger("distributed").setLevel(
            max(logging.getLogger().getEffectiveLevel(), logging.INFO))
        if self.scheduler:
            try:
                self.client = distributed.Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError, ValueError) as exc:
                raise SweepError(f"no Dask scheduler at {self.scheduler}: "
                                 f"{' '.join(str(exc).split())}") from None
        else:
            import dask

            # Worker processes, one thread each: a campaign holds the GIL while it steps.
            # Not daemonic, so that a campaign may start its reference worker as it does
            # under `idhil campaign` (runtime.campaign.references): a long campaign's
            # references then cost it no time, as there.
            dask.config.set({"distributed.worker.daemon": False})
            self._cluster = distributed.LocalCluster(
                n_workers=self.n_workers, threads_per_worker=1, processes=True,
                dashboard_address="127.0.0.1:0", host="127.0.0.1",
                silence_logs=logging.ERROR)
            self.client = distributed.Client(self._cluster)
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self.client is not None:
            self.client.close()
        if self._cluster is not None:
            self._cluster.close()

    @property
    def dashboard(self) -> str:
        """The cluster's dashboard address ("" where it has none: Dask serves it only with
        bokeh installed, for a local cluster here or on the scheduler's machine)."""
        import importlib.util

        if self._cluster is not None and importlib.util.find_spec("bokeh") is None:
            return ""
        try:
            return str(self.client.dashboard_link or "")
        except (AttributeError, KeyError):
            return ""

    def workers(self) -> int:
        """How many workers the cluster has now."""
        return len(self.client.scheduler_info().get("workers", {}))

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """fn(*args) on a worker, its result back (work for which the workers have what it
        needs imported already: the client stays light)."""
        return self.client.submit(fn, *args, pure=False).result()

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any], keys: Sequence[str],
            tick: Callable[[int, int], None] | None = None) -> Iterator[Done]:
        """fn over items, one task each, yielding each outcome as it completes; `tick(done,
        running)` every TICK_S while waiting. `keys` name the tasks (unique per call)."""
        from distributed import wait

        stamp = time.time_ns()
        futures = {self.client.submit(_call, fn, item, key=f"{key}-{stamp}", pure=False): key
                   for key, item in zip(keys, items)}
        pending = set(futures)
        finished = 0
        while pending:
            try:
                done, pending = wait(pending, timeout=TICK_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for fut in done:
                finished += 1
                yield self._outcome(futures[fut], fut)
            if tick is not None:
                tick(finished, min(len(pending), max(self.workers(), 1)))

    @staticmethod
    def _outcome(key: str, fut: Any) -> Done:
        if fut.status == "finished":
            value, worker, wall = fut.result()
            return Done(key, value, "", worker, wall)
        exc = fut.exception()
        return Done(key, None, f"{type(exc).__name__}: {' '.join(str(exc).split())}", "", 0.0)
