"""Where evaluation batches run: in this process, in local worker processes, or on a Dask cluster.

Every executor maps :func:`hisrig.design.problem.evaluate_chunk` over chunks of designs and
returns the results in order.  The chunks are cut by the caller with a fixed size, so the numbers
do not depend on the executor or the number of workers: the same seed gives the same Pareto set
everywhere.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from hisrig.errors import HisrigError

__all__ = ["DaskExecutor", "Executor", "InlineExecutor", "ProcessExecutor", "make_executor"]


class Executor(Protocol):
    """Maps a picklable function over argument tuples, in order."""

    def map(self, fn: Callable[..., Any], items: Sequence[tuple[Any, ...]]) -> list[Any]:
        """``[fn(*item) for item in items]``."""
        ...

    def close(self) -> None:
        """Release workers."""
        ...

    @property
    def description(self) -> str:
        """What runs the work (for logs and reports)."""
        ...


class InlineExecutor:
    """Runs every chunk in this process."""

    description = "in process"

    def map(self, fn: Callable[..., Any], items: Sequence[tuple[Any, ...]]) -> list[Any]:
        """``[fn(*item) for item in items]``."""
        return [fn(*item) for item in items]

    def close(self) -> None:
        """Nothing to release."""


class ProcessExecutor:
    """Local worker processes (``--jobs N``), started with ``spawn`` (no inherited threads or locks)."""

    def __init__(self, jobs: int) -> None:
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        self.jobs = jobs
        self._pool = concurrent.futures.ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))

    @property
    def description(self) -> str:
        """``N local processes``."""
        return f"{self.jobs} local processes"

    def map(self, fn: Callable[..., Any], items: Sequence[tuple[Any, ...]]) -> list[Any]:
        """``[fn(*item) for item in items]`` on the pool."""
        futures = [self._pool.submit(fn, *item) for item in items]
        return [f.result() for f in futures]

    def close(self) -> None:
        """Shut the pool down."""
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor:
    """A Dask distributed cluster (``--scheduler tcp://HOST:PORT``; the ``[cluster]`` extra)."""

    def __init__(self, address: str, timeout_s: float = 30.0) -> None:
        try:
            from distributed import Client
        except ImportError as err:
            raise HisrigError("--scheduler needs Dask distributed: pip install 'hisrig[cluster]'") from err
        self.address = address
        try:
            self._client = Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as err:
            raise HisrigError(f"--scheduler {address}: cannot connect to a Dask scheduler: {err}") from err

    @property
    def description(self) -> str:
        """``Dask scheduler ADDRESS (N workers)``."""
        n = len(self._client.scheduler_info().get("workers", {}))
        return f"Dask scheduler {self.address} ({n} workers)"

    def map(self, fn: Callable[..., Any], items: Sequence[tuple[Any, ...]]) -> list[Any]:
        """Submit every item and gather the results in order."""
        futures = [self._client.submit(fn, *item, pure=False) for item in items]
        return list(self._client.gather(futures))

    def close(self) -> None:
        """Disconnect (the cluster keeps running)."""
        self._client.close()


def make_executor(jobs: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor for ``--jobs`` / ``--scheduler`` (default: in process)."""
    if scheduler:
        return DaskExecutor(scheduler)
    if jobs and jobs > 1:
        return ProcessExecutor(jobs)
    return InlineExecutor()
