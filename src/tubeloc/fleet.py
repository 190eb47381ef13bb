"""Fleets (issue 14 item 3): work split into independent tasks, run here or on a Ray cluster.

An *executor* runs a function over a sequence of argument tuples and yields the results **in
submission order**; the callers (chunked describing of a traversal in
:func:`tubeloc.route.build.build_route_map` and FMPR's pass, one task per method in
:func:`tubeloc.eval.run.evaluate`) merge them in that order, so a run over any executor gives the
same arrays as the single-process run. Executors live in :data:`EXECUTORS`:

* ``"local"`` — every task in this process, one after the other (what the fleet code paths do
  without a cluster; the tests compare both);
* ``"ray"`` — every task a Ray task (``ray.remote``); ``address=None`` starts a local Ray in this
  process, ``"HOST:PORT"`` (or ``"auto"``) joins a running cluster (``ray start --head``).

Ray is an optional extra (``pip install 'tubeloc[ray]'``) imported only when a Ray executor
starts. The tasks are module-level functions of tubeloc: the workers import the same tubeloc
(install it on every node), and inputs are the frames and descriptors of this process (read
here, sent to the workers through Ray's object store), so the nodes need no shared files.
Ray's own serialization moves our objects between our processes; no file is unpickled.
"""

from __future__ import annotations

import logging
import os
import socket
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from tubeloc.errors import ConfigError
from tubeloc.registry import Registry

__all__ = [
    "EXECUTORS",
    "Executor",
    "LocalConfig",
    "LocalExecutor",
    "RayConfig",
    "RayExecutor",
    "chunks",
    "create_executor",
    "parse_ray_address",
]

log = logging.getLogger(__name__)


class Executor(Protocol):
    """What a registered executor provides (constructed from its config, no I/O)."""

    name: str
    config: Any
    chunk: int  # frames per task when a traversal is described in chunks

    def start(self) -> None:
        """Start or join what runs the tasks (ConfigError when it cannot); :meth:`map` calls it."""
        ...

    def share(self, obj: Any) -> Any:
        """A handle passing ``obj`` (large, read-only) to many tasks without a copy per task."""
        ...

    def map(self, fn: Callable[..., Any], items: Iterable[tuple[Any, ...]]) -> Iterator[Any]:
        """``fn(*args)`` for each ``args`` of ``items``, yielded in the order of ``items``.

        ``items`` is consumed lazily (a bounded number of tasks is in flight), so a caller may
        produce them while reading a traversal.
        """
        ...

    def close(self) -> None:
        """Release what :meth:`map` started (a local Ray started in this process stops)."""
        ...


EXECUTORS: Registry[Any] = Registry("executor")  # of Executor classes


def create_executor(name: str, **overrides: Any) -> Any:
    """Executor ``name`` configured by ``overrides`` (validated; ConfigError listing keys)."""
    return EXECUTORS.create(name, **overrides)


def chunks(items: Iterable[Any], size: int) -> Iterator[list[Any]]:
    """``items`` in consecutive lists of ``size`` (the last one shorter).

    Raises:
        ValueError: ``size < 1``.
    """
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    batch: list[Any] = []
    for item in items:
        batch.append(item)
        if len(batch) == size:
            yield batch
            batch = []
    if batch:
        yield batch


# ---- local ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LocalConfig:
    """Settings of the in-process executor."""

    chunk: int = 64  # frames per describing task; the same default as ray's, so both chunk alike


@EXECUTORS.register("local", config=LocalConfig)
class LocalExecutor:
    """Every task in this process, in order (the fleet code paths without a cluster)."""

    def __init__(self, config: LocalConfig | None = None) -> None:
        self.config = config or LocalConfig()
        self.chunk = self.config.chunk

    def start(self) -> None:
        return None

    def share(self, obj: Any) -> Any:
        return obj

    def map(self, fn: Callable[..., Any], items: Iterable[tuple[Any, ...]]) -> Iterator[Any]:
        for args in items:
            yield fn(*args)

    def close(self) -> None:
        return None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- ray --------------------------------------------------------------------------------------


def parse_ray_address(text: str | None) -> str | None:
    """``--ray`` 's value: ``None`` or ``""`` (a local Ray in this process), ``"auto"``,
    ``"HOST:PORT"`` or ``"ray://HOST:PORT"``; returned stripped.

    Raises:
        ConfigError: anything else (e.g. a path taken for the address: write ``--ray=ADDRESS``
            or put ``--ray`` after the positional arguments).
    """
    if text is None or not text.strip():
        return None
    text = text.strip()
    if text == "auto":
        return text
    host, sep, port = text.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(
            f"--ray {text!r}: expected HOST:PORT of a Ray head (e.g. 10.0.0.1:6379), auto, or "
            f"nothing for a local Ray (put --ray after the positional arguments)"
        )
    return text


@dataclass(frozen=True)
class RayConfig:
    """Settings of the Ray executor."""

    address: str | None = None  # ray.init address: None starts a local Ray here; HOST:PORT joins
    num_cpus: int = 0  # CPUs of a local Ray started here (0: all of this machine's)
    chunk: int = 64  # frames per describing task (~0.1-1 s of work at 320 x 240; not tuned)
    max_in_flight: int = 32  # tasks submitted but not collected: bounds the frames held here
    connect_timeout_s: float = 5.0  # seconds to reach HOST:PORT before --ray gives up (exit 2)
    blas_threads: int = 0  # BLAS threads per task; 0: this process's, so float sums match it


@EXECUTORS.register("ray", config=RayConfig)
class RayExecutor:
    """Every task a Ray task, on a local Ray started here or on the cluster at ``address``."""

    def __init__(self, config: RayConfig | None = None) -> None:
        self.config = config or RayConfig()
        self.chunk = self.config.chunk
        self._ray: Any = None
        self._started_here = False
        self._remote: dict[Callable[..., Any], Any] = {}

    def start(self) -> None:
        self._start()

    def _start(self) -> Any:
        if self._ray is not None:
            return self._ray
        try:
            import ray
        except ImportError:
            raise ConfigError(
                "--ray needs Ray, which is not installed: pip install 'tubeloc[ray]'"
            ) from None
        address = parse_ray_address(self.config.address)
        if address is not None and address != "auto":
            _check_reachable(address, self.config.connect_timeout_s)
        if not ray.is_initialized():  # else: the Ray this process already runs (tests, notebooks)
            # log_to_driver: a task's warnings (e.g. FMPR's frame-size one) reach this stderr
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True}
            if address is None and self.config.num_cpus > 0:
                kwargs["num_cpus"] = self.config.num_cpus
            try:
                ray.init(address=address, **kwargs)
            except Exception as exc:  # Ray raises many kinds; the cause stays chained (-v)
                where = address or "a local Ray"
                first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ConfigError(f"--ray {where}: Ray did not start: {first}") from exc
            self._started_here = True
            log.info("Ray started (%s): %s CPUs", address or "local", ray.cluster_resources())
        self._ray = ray
        return ray

    def share(self, obj: Any) -> Any:
        return self._start().put(obj)

    def map(self, fn: Callable[..., Any], items: Iterable[tuple[Any, ...]]) -> Iterator[Any]:
        ray = self._start()
        remote = self._remote.get(fn)
        if remote is None:
            env = {"env_vars": _blas_threads(self.config.blas_threads)}
            remote = self._remote[fn] = ray.remote(fn).options(runtime_env=env)
        pending: deque[Any] = deque()
        limit = max(1, self.config.max_in_flight)
        for args in items:
            pending.append(remote.remote(*args))
            while len(pending) >= limit:
                yield self._get(pending.popleft())
        while pending:
            yield self._get(pending.popleft())

    def _get(self, ref: Any) -> Any:
        from ray.exceptions import RayTaskError

        try:
            return self._ray.get(ref)
        except RayTaskError as exc:  # the task's own exception, as the local run raises it
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise

    def close(self) -> None:
        if self._ray is not None and self._started_here:
            self._ray.shutdown()
        self._ray = None
        self._started_here = False
        self._remote = {}

    def __enter__(self) -> RayExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _blas_threads(threads: int) -> dict[str, str]:
    """The environment that gives a task ``threads`` BLAS threads (0: as many as this process
    has). Ray gives its workers one; OpenBLAS sums a matrix-vector product in another order with
    another thread count (tubing's scores moved in the 7th digit), so the tasks get ours."""
    if threads <= 0:
        given = [os.environ.get(v) for v in _BLAS_VARIABLES]
        count = next((v for v in given if v and v.isdigit()), None)
        if count is None:
            count = str(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                        else os.cpu_count() or 1)  # fmt: skip
        return dict.fromkeys(_BLAS_VARIABLES, count)
    return dict.fromkeys(_BLAS_VARIABLES, str(threads))


# OpenBLAS reads the first of these that is set, then the CPU count
_BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _check_reachable(address: str, timeout: float) -> None:
    """A ConfigError naming ``address`` when nothing listens there (Ray itself retries long)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ConfigError(
            f"--ray {address}: cannot reach a Ray head there ({reason}); start one with "
            f"`ray start --head --port={port}`"
        ) from None
