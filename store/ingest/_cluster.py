"""Ingest and re-analysis tasks on a Dask distributed cluster.

The driver (the process that holds the library's catalog) cuts the work into the same
chunks as the local pool, submits them to the cluster a window at a time and commits
the catalog rows that come back, as the one DuckDB writer.  A task is a pure function
of its chunk: it parses, analyses and encodes its files, writes one frames file into
the library's frames store under a fresh name and returns the catalog rows, nothing
else.  So a task that runs twice (its worker was killed, Dask ran it again elsewhere)
only leaves one more unreferenced frames file, which the next writer removes; the
driver commits each chunk's result once, under motion ids it reserved before
submitting, so the catalog never gets a duplicate or a part of a motion.
"""

from __future__ import annotations

import contextlib
import uuid
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from analysis import MotionLibError

if TYPE_CHECKING:
    from ..library._frames import FramesStore
    from ..library._hashes import KnownContent

#: Chunks in flight per worker thread: enough that a worker never waits for the driver
#: to hand it the next chunk, few enough that the scheduler holds a bounded task graph
#: (a 10^7-file ingest is ~10^5 chunks).
WINDOW_PER_THREAD = 3
#: Seconds to wait for a scheduler and for its first worker.
CONNECT_TIMEOUT_S = 30.0


class ClusterError(MotionLibError):
    """The cluster cannot be reached or cannot do the work (not a file's fault)."""


def _distributed() -> Any:
    try:
        import distributed
    except ModuleNotFoundError:
        raise ClusterError("cluster needs Dask distributed: pip install 'motionlib[cluster]'",
                           params=("cluster",)) from None
    return distributed


@contextlib.contextmanager
def connect(cluster: Any) -> Iterator[Any]:
    """A ``distributed.Client`` for ``cluster``, closed on exit unless it was given.

    Parameters
    ----------
    cluster : str or distributed.Client
        ``"local:N"`` starts a ``LocalCluster`` of N single-threaded worker processes
        for the run; ``"tcp://HOST:PORT"`` (or ``tls://``, ``HOST:PORT``) connects to a
        running scheduler; a ``Client`` is used as it is.
    """
    distributed = _distributed()
    if isinstance(cluster, distributed.Client):
        yield cluster
        return
    text = str(cluster).strip()
    if text.startswith("local:"):
        try:
            n = int(text[6:])
        except ValueError:
            n = 0
        if n < 1:
            raise ClusterError(f"cluster {text}: local:N needs a worker count N >= 1", params=("cluster",))
        local = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                         dashboard_address=":0")
        try:
            client = distributed.Client(local)
            try:
                yield client
            finally:
                client.close()
        finally:
            local.close()
        return
    address = text if "://" in text else f"tcp://{text}"
    try:
        client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {address}: {e}") from None
    try:
        yield client
    finally:
        client.close()


def threads(client: Any) -> int:
    """Worker threads of the cluster, waiting for a first worker to join."""
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except TimeoutError:
        raise ClusterError(f"the Dask scheduler {client.scheduler.address} has no worker "
                           f"after {CONNECT_TIMEOUT_S:g} s") from None
    return max(1, sum(client.nthreads().values()))


def _probe(store: FramesStore, name: str) -> str | None:
    """On a worker: None when it can read ``name`` in the frames store, else why not."""
    try:
        f = store.open(name)
        f.close()
    except Exception as e:  # noqa: BLE001 - the reason goes back to the driver
        return f"{type(e).__name__}: {e}"
    return None


def check_workers(client: Any, store: FramesStore) -> None:
    """Every worker must reach the library's frames store (shared directory or S3).

    The driver writes a small frames file and each worker opens it: a worker on another
    machine that sees some other directory under the same path fails here, before it
    could write frames the driver cannot read.  The probe is removed afterwards.
    """
    import numpy as np

    from ..library._frames import motion_table, write_batch

    name = write_batch(store, [motion_table(0, np.zeros(1), np.zeros((1, 1)))])
    try:
        answers = client.run(_probe, store, name)
    finally:
        store.delete(name)
    bad = {addr: why for addr, why in answers.items() if why is not None}
    if bad:
        addr, why = next(iter(sorted(bad.items())))
        raise ClusterError(f"{len(bad)} of {len(answers)} Dask workers cannot read the frames "
                           f"store {store.uri} (e.g. {addr}: {why}); put the frames on a "
                           "filesystem every worker mounts at the same path, or on S3")


def _ingest_task(chunk: list[tuple[Path, int]], options: Any, known: KnownContent,
                 frames: FramesStore) -> list[tuple[str, Path, Any, int]]:
    from ._prepare import work_chunk, worker_state

    return work_chunk(chunk, worker_state(options, known, frames))


#: A cluster worker's frame readers, one per frames store (footers stay cached).
_READERS: dict[str, Any] = {}


def _analyze_task(tasks: list[tuple], frames: FramesStore, params: Any, pos_m: float
                  ) -> list[tuple[int, Any]]:
    from ..library._frames import FrameReader
    from ._prepare import analyze_one

    reader = _READERS.get(frames.uri)
    if reader is None:
        reader = _READERS[frames.uri] = FrameReader(frames)
    return [analyze_one(task, reader, params, pos_m) for task in tasks]


def _windowed(client: Any, func: Callable, items: Sequence, args: tuple, prefix: str,
              broadcast: Sequence[int] = ()) -> Iterator[tuple[int, Any, BaseException | None]]:
    """``(index, result, error)`` of ``func(item, *args)`` per item, as they complete.

    At most WINDOW_PER_THREAD tasks per worker thread are in flight; each result is
    released as soon as it is read, so workers keep nothing for the driver.  The
    arguments at the positions ``broadcast`` (and large frozensets) are sent to every
    worker once, not with each task.
    """
    distributed = _distributed()
    window = max(2, WINDOW_PER_THREAD * threads(client))
    # the large shared arguments go to the workers once, not once per task
    shared = [client.scatter(a, broadcast=True, hash=False)
              if k in broadcast or (isinstance(a, frozenset) and len(a) > 64) else a
              for k, a in enumerate(args)]
    token = uuid.uuid4().hex[:12]
    futures: dict[Any, int] = {}
    pending = iter(enumerate(items))
    # results are fetched on the client's event loop (as_completed with_results): a
    # sync ``future.result()`` per task raced with rescheduling after a lost worker
    done = distributed.as_completed(loop=client.loop, with_results=True, raise_errors=False)

    def submit_next() -> None:
        nxt = next(pending, None)
        if nxt is not None:
            i, item = nxt
            fut = client.submit(func, item, *shared, key=f"{prefix}-{token}-{i}", pure=False)
            futures[fut] = i
            done.add(fut)

    try:
        for _ in range(window):
            submit_next()
        for fut, result in done:
            i = futures.pop(fut)
            error = None
            if fut.status != "finished":  # error or cancelled: reported, not fatal
                error = result[1] if isinstance(result, tuple) else result
                if not isinstance(error, BaseException):
                    error = ClusterError(f"task {fut.key} ended {fut.status}")
                result = None
            fut.release()
            submit_next()
            yield i, result, error
    finally:
        for fut in list(futures):
            fut.cancel()


def ingest_results(client: Any, chunks: Sequence[list[tuple[Path, int]]], options: Any,
                   known: KnownContent, frames: FramesStore
                   ) -> Iterator[list[tuple[str, Path, Any, int]]]:
    """The per-file results of each chunk, as the local pool's ``_results`` gives them.

    A chunk the cluster could not finish (its workers kept dying: Dask's
    ``KilledWorker``, or an error outside the per-file handling) reports each of its
    files as failed with the reason; a re-run does them again.
    """
    from ._prepare import _size

    check_workers(client, frames)
    for i, result, error in _windowed(client, _ingest_task, chunks, (options, known, frames),
                                      "motionlib-ingest"):
        if error is None:
            yield result
            continue
        why = f"{type(error).__name__}: {error}"
        yield [("fail", path, f"{path}: not ingested, the cluster task failed ({why})",
                _size(path)) for path, _ in chunks[i]]


def analyze_results(client: Any, tasks: Sequence[tuple], frames: FramesStore, params: Any,
                    pos_m: float, per_task: int = 64) -> Iterator[tuple[int, Any, Any]]:
    """``(motion id, structure, None)`` of each stored motion, analysed on the cluster, or
    ``(motion id, None, DamagedMotion)`` for one whose frames fail their checks.

    Motions go in tasks of ``per_task``, in frames-file order so a task reads few files.
    A task that fails stops the run (a stored motion has no per-file excuse to fail);
    what was committed stays, and a re-run resumes the parameter set.
    """
    check_workers(client, frames)
    groups = [list(tasks[i:i + per_task]) for i in range(0, len(tasks), per_task)]
    for _, result, error in _windowed(client, _analyze_task, groups, (frames, params, pos_m),
                                      "motionlib-analyze"):
        if error is not None:
            raise ClusterError(f"re-analysis on the cluster failed: {type(error).__name__}: "
                               f"{error}") from error
        yield from result
