"""Where the chunks of a long job run: spawned processes on this machine, or Ray tasks.

``hmpc collect`` and ``hmpc table1`` (and ``hmpc sweep`` through it) cut their work into
chunks, each simulated from the recipe and a seed of its own and saved atomically by the
function that simulates it; a rerun skips the chunks on disk. :meth:`Backend.run` is the one
place that runs those functions:

- ``backend: process`` (the default): ``workers`` spawned processes on this machine, one per
  core; one worker runs the chunks in this process.
- ``backend: ray``: one Ray task per chunk, with the resources of the recipe's ``ray`` section
  (``num_cpus_per_worker``, ``num_gpus_per_worker``; ``threads_per_worker`` torch threads in
  each). ``address: null`` starts a local Ray of ``workers x num_cpus_per_worker`` CPUs for
  the run (stopped after it); an address (``auto``, ``HOST:PORT``, ``ray://...``) joins a
  running cluster, whose resources then set how many chunks run at once. Every node must see
  this working directory at the same path (a shared filesystem): the tasks read the recipe's
  files and write the chunks there, so the chunk files are the very ones the process backend
  writes, and a run on either backend resumes on the other.

Why not torchrl's ``RayCollector`` (``Collector(backend="ray")``): it keeps long-lived
collector actors that step their envs, resetting on ``done``, and yields batches of
``frames_per_batch`` frames in the order the actors deliver them, with seeds chained from one
actor to the next. Our unit is a chunk: a fresh batched env seeded by its index, a fixed set
of trials (random arms drawn from that seed, or Table I's rows side by side on listed arms,
the oracle planning on clones of its own env), run to a fixed length and written as one file
that a rerun skips. With actors the data would depend on how many there are and on the order
their batches arrive; with one task per chunk it depends on the seed alone.

With ``threads_per_worker: 1`` (the default, and always on the process backend) a chunk's
numbers are the same on both backends, bit for bit; more torch threads may round the learned
models' sums differently.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

from hmpc.config import UserError

BACKENDS = ("process", "ray")
RAY_DEFAULTS: dict[str, Any] = {
    "address": None,
    "num_cpus_per_worker": 1,
    "threads_per_worker": 1,
    "num_gpus_per_worker": 0,
}
RAY_EXTRA = "pip install -e '.[ray]'"
T = TypeVar("T")
R = TypeVar("R")


def import_ray():
    """The ``ray`` module, or a :class:`UserError` that names the extra to install."""
    try:
        import ray
    except ImportError:
        raise UserError(f"backend: ray needs the ray extra: {RAY_EXTRA}") from None
    return ray


def _positive(value: Any, where: str, integer: bool) -> None:
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or value < (1 if integer else 0):
        need = "an int >= 1" if integer else "a number >= 0"
        raise UserError(f"{where} must be {need}, got {value!r}")


@dataclass(frozen=True)
class Backend:
    """What runs a job's chunks (see the module's docstring); built by :meth:`from_recipe`.

    Example:
        >>> Backend.from_recipe({"workers": 2}).describe()
        'process backend: 2 spawned worker processes on this machine, 1 torch thread each'
        >>> Backend.from_recipe({"workers": 2, "ray": {"threads_per_worker": 4}}).threads
        1
    """

    kind: str = "process"
    workers: int = 1
    address: str | None = None
    num_cpus_per_worker: int = 1
    threads_per_worker: int = 1
    num_gpus_per_worker: float = 0

    @classmethod
    def from_recipe(cls, recipe: Mapping[str, Any], where: str = "recipe") -> Backend:
        """The recipe's ``workers``, ``backend`` (absent: process) and ``ray`` section (absent
        keys: :data:`RAY_DEFAULTS`); a bad value, or ``ray`` not installed, is a
        :class:`UserError`."""
        kind = recipe.get("backend", "process")
        if kind not in BACKENDS:
            raise UserError(f"{where}.backend must be one of {BACKENDS}, got {kind!r}")
        section = recipe.get("ray") or {}
        if not isinstance(section, Mapping) or set(section) - set(RAY_DEFAULTS):
            raise UserError(f"{where}.ray takes {sorted(RAY_DEFAULTS)}, got {section!r}")
        ray = {**RAY_DEFAULTS, **section}
        _positive(recipe["workers"], f"{where}.workers", integer=True)
        for key in ("num_cpus_per_worker", "threads_per_worker"):
            _positive(ray[key], f"{where}.ray.{key}", integer=True)
        _positive(ray["num_gpus_per_worker"], f"{where}.ray.num_gpus_per_worker", integer=False)
        if ray["address"] is not None and not isinstance(ray["address"], str):
            raise UserError(
                f"{where}.ray.address must be null or a Ray address, got {ray['address']!r}"
            )
        if kind == "ray":
            import_ray()  # fail before the first simulation
        return cls(kind, recipe["workers"], **ray)

    @property
    def threads(self) -> int:
        """Torch threads in one chunk's worker: 1 on the process backend (a worker per core)."""
        return self.threads_per_worker if self.kind == "ray" else 1

    def in_this_process(self, jobs: int) -> bool:
        """Whether :meth:`run` runs ``jobs`` jobs here, one after another (one process
        worker, or one job): a progress bar inside a job then shows, uninterleaved."""
        return self.kind == "process" and min(self.workers, jobs) == 1

    def describe(self, resources: Mapping[str, float] | None = None, joined: bool = False) -> str:
        """One line on what runs where (``resources``: the Ray cluster's, once joined;
        ``joined``: Ray was already running in this process, as in a notebook)."""
        if self.kind == "process":
            if self.workers == 1:
                return "process backend: 1 worker (this process), 1 torch thread"
            return (
                f"process backend: {self.workers} spawned worker processes on this machine, "
                "1 torch thread each"
            )
        where = "a local Ray started here" if self.address is None else f"Ray at {self.address}"
        if joined:
            where = "the Ray already running in this process"
        if resources is not None:
            where += f" ({resources.get('CPU', 0):g} CPUs, {resources.get('GPU', 0):g} GPUs)"
        at_once = f"{self.workers} at once" if self.address is None else "as the cluster fits"
        return (
            f"ray backend: {where}; one task per chunk, {at_once}, each "
            f"{self.num_cpus_per_worker} CPU, {self.threads_per_worker} torch thread, "
            f"{self.num_gpus_per_worker:g} GPU"
        )

    def run(
        self, fn: Callable[[T], R], jobs: list[T], kept: str, fresh_process: bool = False
    ) -> Iterator[R]:
        """``fn(job)`` for every job, results as they finish, after one line on stderr that
        says what runs where. A job that raises re-raises here and the jobs not yet started are
        cancelled; a worker that dies (a crash, the OOM killer, a lost node) is a
        ``RuntimeError`` whose message ends with ``kept`` (what a rerun resumes from).
        ``fresh_process``: no worker process runs a second job (a long job's memory and
        threads do not carry over to the next)."""
        if not jobs:
            return
        if self.kind == "ray":
            yield from self._in_ray(fn, jobs, kept, fresh_process)
            return
        workers = min(self.workers, len(jobs))
        print(Backend(workers=workers).describe(), file=sys.stderr)
        if self.in_this_process(len(jobs)):
            for job in jobs:
                yield fn(job)
        else:
            yield from in_processes(fn, jobs, workers, kept, fresh_process)

    def _in_ray(
        self, fn: Callable[[T], R], jobs: list[T], kept: str, fresh_process: bool
    ) -> Iterator[R]:
        ray = import_ray()
        started = not ray.is_initialized()
        if started and self.address is None:  # "local": never a cluster found on this machine
            with _workers_at_our_niceness():
                ray.init(
                    address="local",
                    num_cpus=self.workers * self.num_cpus_per_worker,
                    include_dashboard=False,
                    log_to_driver=False,
                )
        elif started:
            ray.init(address=self.address, log_to_driver=False)
        try:
            resources = ray.cluster_resources()
            print(self.describe(resources, joined=not started), file=sys.stderr)
            if self.num_gpus_per_worker > resources.get("GPU", 0):
                raise UserError(
                    f"ray.num_gpus_per_worker is {self.num_gpus_per_worker:g}, but the Ray "
                    f"cluster has {resources.get('GPU', 0):g} GPUs"
                )
            options: dict[str, Any] = {
                "num_cpus": self.num_cpus_per_worker,
                "num_gpus": self.num_gpus_per_worker,
            }
            if fresh_process:  # else Ray's default: a worker runs task after task
                options["max_calls"] = 1
            task = ray.remote(**options)(_in_directory)
            cwd = os.getcwd()
            pending = [task.remote(fn, job, cwd) for job in jobs]
            try:
                while pending:
                    done, pending = ray.wait(pending, num_returns=1)
                    yield ray.get(done[0])
            except ray.exceptions.RayTaskError as err:  # the job's own exception, as on the
                cause = err.cause  # process backend (Ray's own when it could not pickle it)
                raise (cause if isinstance(cause, BaseException) else err) from None
            except ray.exceptions.RayError as err:
                raise RuntimeError(
                    f"a Ray worker died before its job ended ({type(err).__name__}); {kept}: "
                    "rerun the same command to resume"
                ) from None
            finally:  # else the cluster would go on with the jobs nobody waits for
                for ref in pending:
                    ray.cancel(ref)
        finally:
            if started:
                ray.shutdown()


@contextmanager
def _workers_at_our_niceness() -> Iterator[None]:
    """A local Ray started inside runs its workers at this process's niceness. Ray's own
    default is 15 (ray-project/ray#24928): beside any other job on the machine its tasks then
    get almost no CPU, and a run on this backend stalls where the process backend does not.
    A ``RAY_worker_niceness`` already in the environment is left as it is."""
    key = "RAY_worker_niceness"
    if key in os.environ:
        yield
        return
    os.environ[key] = str(os.nice(0))  # read once, when ray.init starts the raylet
    try:
        yield
    finally:
        del os.environ[key]


def _in_directory(fn: Callable[[T], R], job: T, cwd: str) -> R:
    """``fn(job)`` in the driver's working directory (a Ray task: the recipes' relative paths
    then read the same files as on the process backend, on every node)."""
    os.chdir(cwd)
    return fn(job)


def in_processes(
    fn: Callable[[T], R], jobs: list[T], workers: int, kept: str, fresh_process: bool = False
) -> Iterator[R]:
    """``fn(job)`` for every job in ``workers`` spawned processes, results as they finish. A
    worker that dies (a crash, the OOM killer) raises ``RuntimeError`` here instead of
    leaving the run waiting forever for its job; ``kept`` says what survives for a rerun. A
    job that raises re-raises here, and the jobs not yet started are cancelled.

    ``fresh_process`` gives each job a new process: a long run's workers grow (~0.2 MB of RSS
    per simulated env and minute in a Table I oracle chunk), and two 25-47 min oracle workers
    once died together in CPython's thread-state setup. Collection keeps its workers: a new
    process costs ~5 s of imports against ~25 s per chunk of random trials."""
    context = mp.get_context("spawn")
    per_child = 1 if fresh_process else None
    with ProcessPoolExecutor(workers, mp_context=context, max_tasks_per_child=per_child) as pool:
        futures = [pool.submit(fn, job) for job in jobs]
        try:
            for future in as_completed(futures):
                yield future.result()
        except BrokenProcessPool:
            raise RuntimeError(
                f"a worker process died before its job ended; {kept}: rerun the same command "
                "to resume"
            ) from None
        finally:  # else leaving the pool would first run every job still queued
            for future in futures:
                future.cancel()


def worker_threads(recipe: Mapping[str, Any]) -> int:
    """Torch threads for one chunk of ``recipe``: :attr:`Backend.threads`."""
    return Backend.from_recipe(recipe).threads


__all__ = ["BACKENDS", "Backend", "import_ray", "in_processes", "worker_threads"]
