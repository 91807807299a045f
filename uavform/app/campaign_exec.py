"""Where a campaign's chunks run (:func:`uavform.app.campaign.run_campaign`): a local process
pool (``--executor process``) or a Dask distributed cluster (``--executor dask``) — a
``LocalCluster`` the command starts and stops itself, or an existing cluster at
``--scheduler ADDRESS`` (the command then only connects a client and closes it).

The unit of work is a chunk of runs, :func:`uavform.app.campaign.run_chunk`.  On a Dask
cluster every chunk carries the config's text and the files it names by a relative path
(hold profiles): a worker that sees the same files at the same path (a LocalCluster, a
shared filesystem) reads them there, any other writes them into a private temporary
directory laid out as beside the config — remote workers need uavform installed, not the
config files.  Whatever the executor, a run's values are drawn by the caller from the run's
own seed, so the results do not depend on where or in which chunk a run ran.

Ctrl-C / SIGTERM (a KeyboardInterrupt here) or an error: what is queued is cancelled, the
workers this command started are ended (the process pool's at once, the LocalCluster with
it) and the exception goes on; what finished has already been handed to ``on_done``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

from uavform.errors import InvalidValueError, UavformError

EXECUTORS = ("process", "dask")
#: how long ``--scheduler`` may take to answer, and to have at least one worker [s]
SCHEDULER_CONNECT_TIMEOUT_S = 5.0
SCHEDULER_WORKER_WAIT_S = 10.0
#: the default chunk: several per worker (progress, load balance, little lost on Ctrl-C),
#: at most this many runs
MAX_DEFAULT_CHUNK = 8

Item = tuple[int, dict[str, Any]]
Result = list[tuple[int, dict[str, Any], dict[str, Any]]]
OnDone = Callable[[Result], None]


class ChunkError(UavformError):
    """A run of a chunk failed on a worker: the worker's error as text (uavform's
    value errors do not survive pickling back to the caller)."""


def default_chunk(runs: int, workers: int) -> int:
    """ceil(runs / (4 workers)): each worker gets about four chunks; 1..MAX_DEFAULT_CHUNK."""
    return max(1, min(MAX_DEFAULT_CHUNK, math.ceil(runs / (4 * max(1, workers)))))


def split(items: Sequence[Item], size: int) -> list[list[Item]]:
    return [list(items[k : k + size]) for k in range(0, len(items), size)]


def _chunk_task(
    config_path: str, base: Sequence[str], items: Sequence[Item], engine: str = "auto"
) -> Result:
    from uavform.app.campaign import run_chunk

    try:
        return run_chunk(config_path, base, items, engine)
    except UavformError as e:
        a, b = items[0][0], items[-1][0]
        which = f"run {a}" if a == b else f"one of runs {a}-{b}"
        raise ChunkError(f"{which} failed: {e}") from None


def _worker_init() -> None:
    """Pool workers leave Ctrl-C to the parent (it cancels what is pending and keeps what
    is done); SIGTERM ends them (not the parent's handler they were forked with, which would
    turn it into an exception the pool sends back as a result and goes on)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _collect(finished: Sequence[Any], on_done: OnDone) -> None:
    """Hand every successful chunk of ``finished`` on, then raise the first error."""
    error: BaseException | None = None
    for fut in finished:
        if fut.exception() is None:
            on_done(fut.result())
        elif error is None:
            error = fut.exception()
    if error is not None:
        raise error


def run_process(
    config_path: str, base: Sequence[str], chunks: Sequence[list[Item]], workers: int,
    on_done: OnDone, engine: str = "auto",
) -> None:  # fmt: skip
    pool = ProcessPoolExecutor(max_workers=min(workers, len(chunks)), initializer=_worker_init)
    try:
        pending: set[Future[Result]] = {
            pool.submit(_chunk_task, config_path, base, c, engine) for c in chunks
        }
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            _collect(list(finished), on_done)
    except BaseException:
        # the running chunks' results would be dropped anyway: end their workers now
        # (ProcessPoolExecutor.terminate_workers is Python 3.14+)
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.terminate()
        raise
    finally:
        pool.shutdown(wait=True)


# ------------------------------------------------------------------------------------------
# Dask


def _ignore_sigint_plugin() -> Any:
    from distributed import WorkerPlugin

    class IgnoreSigint(WorkerPlugin):
        """A terminal's Ctrl-C reaches the LocalCluster's workers too: they leave it to the
        command, which closes the cluster."""

        def setup(self, worker: Any) -> None:
            import signal

            signal.signal(signal.SIGINT, signal.SIG_IGN)

    return IgnoreSigint()


@contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A client of the cluster at ``scheduler``, or of a LocalCluster of ``workers``
    single-threaded worker processes (loopback only, no dashboard) that is closed on leaving,
    whatever the reason."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT_S, set_as_default=False)
        except Exception as e:
            raise InvalidValueError(
                "--scheduler", scheduler,
                f"the address of a reachable Dask scheduler, e.g. tcp://HOST:8786 "
                f"({type(e).__name__}: {e or 'no answer'})",
            ) from None  # fmt: skip
        try:
            try:
                client.wait_for_workers(1, timeout=SCHEDULER_WORKER_WAIT_S)
            except Exception:
                raise InvalidValueError(
                    "--scheduler", scheduler,
                    f"a scheduler with at least one worker (none within "
                    f"{SCHEDULER_WORKER_WAIT_S:g} s; start them with `dask worker {scheduler} "
                    f"--nthreads 1`)",
                ) from None  # fmt: skip
            yield client
        finally:
            client.close()
        return
    cluster = LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        dashboard_address=None,  # no dashboard; the health routes on a free loopback port
        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=logging.CRITICAL,
    )  # fmt: skip
    try:
        client = Client(cluster, set_as_default=False)
        try:
            client.register_plugin(_ignore_sigint_plugin(), name="uavform-ignore-sigint")
            yield client
        finally:
            client.close()
    finally:
        cluster.close()


def _named_files(data: Any) -> set[str]:
    """The relative paths a config names (``profile = "..."`` tables)."""
    if isinstance(data, Mapping):
        out = {
            v for k, v in data.items()
            if k == "profile" and isinstance(v, str) and not os.path.isabs(v)
        }  # fmt: skip
        for v in data.values():
            out |= _named_files(v)
        return out
    if isinstance(data, list):
        return set().union(*(_named_files(v) for v in data))
    return set()


def shipment(config_path: str, base: Sequence[str], chunks: Sequence[list[Item]]) -> dict[str, str]:
    """The config's text (key ``""``) and that of the files it names by a relative path,
    with the base overrides and the varied values applied (a missing file is left to the
    worker's config error)."""
    from uavform.app import config

    data = config.load_dict(config_path)
    for text in base:
        config.apply_override(data, *config.parse_override(text))
    names = _named_files(data) | {
        v for c in chunks for _, values in c for k, v in values.items()
        if k.endswith(".profile") and isinstance(v, str) and not os.path.isabs(v)
    }  # fmt: skip
    parent = Path(config_path).parent
    files = {"": Path(config_path).read_text(encoding="utf-8")}
    for name in sorted(names):
        with suppress(OSError):
            files[name] = (parent / name).read_text(encoding="utf-8")
    return files


_MATERIALISED: dict[int, str] = {}


def _materialise(name: str, files: Mapping[str, str]) -> str:
    """Write the shipped files into a private temporary directory, the config at a depth
    that keeps its ``../`` references inside; its path (once per worker process)."""
    import atexit
    import shutil
    import tempfile

    key = hash((name, tuple(sorted(files.items()))))
    if key in _MATERIALISED:
        return _MATERIALISED[key]
    root = Path(tempfile.mkdtemp(prefix="uavform-campaign-"))
    atexit.register(shutil.rmtree, root, True)
    ups = [Path(os.path.normpath(n)).parts for n in files if n]
    depth = max((next((k for k, x in enumerate(u) if x != os.pardir), 0) for u in ups), default=0)
    cdir = root.joinpath(*(["c"] * depth))
    for rel, text in files.items():
        path = cdir / name if not rel else Path(os.path.normpath(cdir / rel))
        if root not in path.parents:
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
    _MATERIALISED[key] = str(cdir / name)
    return _MATERIALISED[key]


def run_shipped_chunk(
    config_path: str,
    files: Mapping[str, str],
    base: Sequence[str],
    items: Sequence[Item],
    engine: str = "auto",
) -> Result:
    """A chunk on a Dask worker: the config at ``config_path`` if it and the files it names
    are there as shipped, else the shipped copy."""
    p = Path(config_path)
    try:
        here = all(
            (p if not rel else p.parent / rel).read_text(encoding="utf-8") == text
            for rel, text in files.items()
        )
    except (OSError, UnicodeDecodeError):
        here = False
    return _chunk_task(config_path if here else _materialise(p.name, files), base, items, engine)


def run_dask(
    config_path: str, base: Sequence[str], items: Sequence[Item], chunk: int | None,
    workers: int, scheduler: str | None, on_done: OnDone, engine: str = "auto",
) -> None:  # fmt: skip
    from distributed import as_completed

    with dask_client(scheduler, workers) as client:
        threads = sum(client.nthreads().values()) or workers
        chunks = split(items, chunk or default_chunk(len(items), threads))
        files = shipment(config_path, base, chunks)
        futures = [
            client.submit(run_shipped_chunk, config_path, files, base, c, engine, pure=False)
            for c in chunks
        ]
        try:
            for batch in as_completed(futures, loop=client.loop).batches():
                _collect(batch, on_done)
        except BaseException as e:
            client.cancel(futures)
            if isinstance(e, ImportError):
                raise ChunkError(
                    f"--scheduler {scheduler}: a worker could not import uavform ({e}); "
                    "every worker needs the same uavform installed"
                ) from None
            raise


def execute(
    executor: str, config_path: str, base: Sequence[str], items: Sequence[Item],
    chunk: int | None, workers: int, scheduler: str | None, on_done: OnDone,
    engine: str = "auto",
) -> None:  # fmt: skip
    """Run ``items`` (run, values) in chunks of ``chunk`` runs (None: :func:`default_chunk`)
    on ``executor``, each run on ``engine`` (campaign.run_chunk); ``on_done`` receives each
    finished chunk's results."""
    if executor not in EXECUTORS:
        raise InvalidValueError("--executor", executor, " or ".join(EXECUTORS))
    if scheduler is not None and executor != "dask":
        raise InvalidValueError("--scheduler", scheduler, "only with --executor dask")
    if not items:
        return
    if executor == "dask":
        run_dask(config_path, base, items, chunk, workers, scheduler, on_done, engine)
        return
    chunks = split(items, chunk or default_chunk(len(items), workers))
    run_process(config_path, base, chunks, workers, on_done, engine)


__all__ = [
    "EXECUTORS",
    "ChunkError",
    "dask_client",
    "default_chunk",
    "execute",
    "run_shipped_chunk",
    "shipment",
    "split",
]
