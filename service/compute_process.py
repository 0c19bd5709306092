"""The models in a child process (`Settings.compute = "process"`), so forwards run under their own interpreter lock.

In-process ("thread", the default), the compute thread's per-op Python dispatch, the event loop and the conversion
threads share one GIL: while one parses a request or writes a response, the forward waits for its next op, and the
other way round. Here the parent keeps everything that touches a client (gRPC, REST, conversion, admission,
batching, metrics) and its single compute thread hands each stacked group to one spawned child, which owns the
models and runs exactly the in-process code (`Predictor.run_group` of a thread-mode Predictor loaded from the same
settings), so responses are bit-identical to the thread mode's. Payloads and results travel pickled (numpy arrays:
a few hundred kB per batch of 64 targets).

A child that dies (killed, out of memory) fails the groups in flight with ModelNotReady (UNAVAILABLE: the client
retries) and is started again for the next group; its start (loading the bundles) happens on the compute thread, so
queued work waits for it instead of failing.
"""

from __future__ import annotations

import logging
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any

from service.errors import ModelNotReady

if TYPE_CHECKING:
    from service.predictor import Predictor
    from service.settings import Settings

log = logging.getLogger(__name__)

_CHILD: dict[str, Predictor] = {}  # the child's own thread-mode Predictor (empty in the parent)


def _child_init(settings_json: str) -> None:
    import signal

    import torch

    # the parent owns the shutdown (NOT_SERVING, drain, then it closes the pool): a Ctrl-C to the process group or a
    # SIGTERM must not kill the child under the batches still draining; a dead parent closes the pipe and the child
    # exits on its own
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)

    from service.predictor import Predictor
    from service.settings import Settings

    settings = Settings.model_validate_json(settings_json)
    if settings.torch_threads:
        torch.set_num_threads(settings.torch_threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        _CHILD["predictor"] = Predictor.load(settings.model_copy(update={"compute": "thread"}))
    except Exception as exc:  # kept for _child_ping: the parent reports it in one line, no initializer traceback
        _CHILD["error"] = exc


def _child_run(domain: str, key: str, payloads: list[Any]) -> list[Any]:
    return _CHILD["predictor"].run_group(domain, key, payloads)


def _child_ping() -> None:
    if "error" in _CHILD:
        raise _CHILD["error"]


class ComputeProcess:
    """One spawned child that loads the settings' bundles and runs groups for the parent's compute thread."""

    def __init__(self, settings: Settings):
        self._settings_json = settings.model_copy(update={"compute": "thread"}).model_dump_json()
        self._pool: ProcessPoolExecutor | None = None
        self.starts = 0

    def _ensure(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_child_init, initargs=(self._settings_json,))
            self.starts += 1
            try:
                self._pool.submit(_child_ping).result()  # the bundles are loaded now: a failure says why here
            except BaseException:
                self.close()
                raise
        return self._pool

    def start(self) -> None:
        """Start the child and load its bundles (raises what loading raised there, e.g. BundleError)."""
        try:
            self._ensure()
        except BrokenProcessPool as exc:
            raise RuntimeError("the compute process exited while loading the bundles") from exc

    def run(self, domain: str, key: str, payloads: list[Any]) -> list[Any]:
        """Run one group in the child (blocking: called on the parent's single compute thread)."""
        try:
            pool = self._ensure()
            return pool.submit(_child_run, domain, key, payloads).result()
        except BrokenProcessPool as exc:
            log.error("the compute process died; it is started again for the next batch")
            self.close()
            raise ModelNotReady("the compute process died while running this batch; retry") from exc

    def pid(self) -> int | None:
        """The child's process id (None before the first start)."""
        procs = getattr(self._pool, "_processes", None) or {}
        return next(iter(procs), None)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
