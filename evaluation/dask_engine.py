"""``--engine dask``: trials on a ``dask.distributed`` cluster (a ``LocalCluster`` here, or a real one).

Each trial is one task calling :func:`evaluation.runner.run_one`; its row comes back to the runner's single
writer (``record``), which appends it to ``trials.jsonl``, drops a duplicate trial id and ticks the progress.
A worker that dies mid-trial has its task re-run elsewhere (``retries``); a trial that still cannot finish is
recorded as a failure row, like any other error.  On a real cluster every worker needs the project's venv and
the repository on its ``PYTHONPATH`` (``render_configs/README.md``).
"""

from __future__ import annotations

import threading

__all__ = ["DaskRun", "DaskEngineError", "dask_trial", "RETRIES"]

#: How often a task is re-run after its worker died (dask's ``retries``).
RETRIES = 3

_CONTEXTS: dict[str, object] = {}


class DaskEngineError(RuntimeError):
    """dask is missing or the scheduler cannot be reached; the message says what to do."""


def dask_trial(cfg: dict, i: int) -> dict:
    """Run trial ``i`` on a dask worker; the per-process :class:`~evaluation.trial.Context` is built once per
    config and kept for the worker's later tasks."""
    from .config import config_hash
    from .runner import run_one
    from .trial import Context
    h = config_hash(cfg)
    ctx = _CONTEXTS.get(h)
    if ctx is None:
        ctx = _CONTEXTS[h] = Context(cfg)
    return run_one(cfg, i, ctx)


class DaskRun:
    """Submit ``ids`` at construction; a background thread hands each finished row to ``record``.

    ``scheduler``: address of a running scheduler (``tcp://host:8786``); None starts a ``LocalCluster`` of
    ``workers`` single-threaded processes (no dashboard) that :meth:`close` shuts down.  ``fn(cfg, i) -> row``:
    the task, :func:`dask_trial` unless given.
    """

    def __init__(self, cfg: dict, ids, record, workers: int = 1, scheduler: str | None = None, quiet=False,
                 fn=None):
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError as e:
            raise DaskEngineError("--engine dask needs dask.distributed: pip install -r requirements.txt "
                                  f"(import failed: {e})") from None
        from .config import config_hash
        from .runner import failure_row
        self._cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="30s")
            except (OSError, TimeoutError, ValueError) as e:
                raise DaskEngineError(f"cannot reach the dask scheduler at {scheduler!r} ({e}); start one with "
                                      "'dask scheduler' and give its tcp://host:port") from None
        else:
            self._cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=50 if quiet else 30)
            self.client = Client(self._cluster)
        h = config_hash(cfg)
        # The config goes with every task (a few kB), not scattered: scattered data lives on the workers that got
        # it, and a worker dying before the copies were made took the config of every trial with it (the
        # retried trials were then cancelled, "already forgotten", on a loaded 2-core machine).
        # Key per (config, trial): a resubmitted trial is the same task, never a second copy.
        self._futures = {self.client.submit(fn or dask_trial, cfg, i, key=f"anthropose-trial-{h}-{i}", retries=RETRIES,
                                            pure=False): i for i in ids}
        self.errors: list[str] = []

        def drain():
            for fut in as_completed(list(self._futures)):
                i = self._futures[fut]
                try:
                    row = fut.result()
                except Exception as e:  # noqa: BLE001 - a worker lost for good: the trial is a failure row
                    self.errors.append(f"trial {i}: {type(e).__name__}: {e}")
                    row = failure_row(cfg, i, f"dask: {type(e).__name__}: {e}")
                record(row)
        self._thread = threading.Thread(target=drain, name="anthropose-dask-drain", daemon=True)
        self._thread.start()

    def wait(self):
        self._thread.join()

    def close(self):
        try:
            if self._thread.is_alive():
                self.client.cancel(list(self._futures))
            self.client.close()
        finally:
            if self._cluster is not None:
                self._cluster.close()
