"""What walkit-data sets up in the worker processes of a `local:N` cluster (needs Dask)."""

from __future__ import annotations

import signal
import threading

from distributed import Worker
from distributed.diagnostics.plugin import WorkerPlugin


class IgnoreInterrupts(WorkerPlugin):
    """The worker process ignores SIGINT: Ctrl-C in a terminal reaches the whole process group,
    and the client stops the tasks itself (waiting for them), where each worker would print a
    KeyboardInterrupt traceback and die mid-write."""

    def setup(self, worker: Worker) -> None:
        # A worker's plugins are set up on its event loop, the process's main thread.
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
