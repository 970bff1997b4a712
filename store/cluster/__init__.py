"""Running ingest and re-analysis on a Dask distributed cluster (see docs/cluster.md).

``store.ingest(lib, paths, cluster="tcp://HOST:PORT")`` (or ``"local:N"``, or a
``distributed.Client``) sends the per-file work to the cluster's workers; the calling
process stays the library's one catalog writer.  Needs ``pip install 'motionlib[cluster]'``.
"""

from ._dask import ClusterError, analyze_results, check_workers, connect, ingest_results, threads

__all__ = ["ClusterError", "analyze_results", "check_workers", "connect", "ingest_results",
           "threads"]
