"""The models in a child process (`Settings.compute = "process"`), so forwards run under their own interpreter lock.

In-process ("thread"), the compute thread's per-op Python dispatch, the event loop and the conversion threads share
one GIL: while one parses a request or writes a response, the forward waits for its next op, and the other way
round. Here the parent keeps everything that touches a client (gRPC, REST, conversion, admission, batching, metrics)
and its single compute thread hands each stacked group to one spawned child over a pipe; the child owns the models
and runs exactly the in-process code (`Predictor.run_group` of a thread-mode Predictor loaded from the same
settings), so responses are bit-identical to the thread mode's. Payloads and results travel pickled (numpy arrays:
a few hundred kB per batch of 64 targets); the compute thread blocks on the pipe without holding the GIL, and no
other thread takes part (no executor feeder or manager threads: one send and one receive per batch).

A child that dies (killed, out of memory) fails the group in flight with ModelNotReady (UNAVAILABLE: the client
retries) and is started again for the next group; its start (loading the bundles) happens on the compute thread, so
queued work waits for it instead of failing.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import threading
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

from service.cpu_pinning import CpuSplit, available_cpus, cpu_quota, pin_this_process, plan_split
from service.errors import ModelNotReady

if TYPE_CHECKING:
    from multiprocessing.process import BaseProcess

    from service.settings import Settings

log = logging.getLogger(__name__)

STOP_WAIT_S = 10.0  # close(): how long the child may take to exit after its pipe closed


def _child_main(conn: Connection, settings_json: str, compute_cpus: tuple[int, ...] | None = None) -> None:
    """The child: pin itself to `compute_cpus` (when given), load the bundles, say ("ready", None) or
    ("error", exc), then answer groups until the pipe closes."""
    import signal

    if compute_cpus:
        pin_this_process(compute_cpus)  # before torch starts its threads (they inherit the mask)

    # the parent owns the shutdown (NOT_SERVING, drain, then it closes the pipe): a Ctrl-C to the process group or a
    # SIGTERM must not kill the child under the batches still draining; a dead parent closes the pipe
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    import torch

    from service.predictor import Predictor
    from service.settings import Settings

    try:
        settings = Settings.model_validate_json(settings_json)
        if settings.torch_threads:
            torch.set_num_threads(settings.torch_threads)
        torch.use_deterministic_algorithms(True, warn_only=True)
        predictor = Predictor.load(settings)
    except Exception as exc:
        _send(conn, ("error", exc))
        return
    _send(conn, ("ready", None))
    while True:
        try:
            domain, key, payloads = conn.recv()
        except (EOFError, OSError):
            # the parent has drained and closed the pipe: nothing here is left to flush or save, so skip the
            # interpreter's teardown of torch (about 1.2 s on this CPU, which the parent's exit waited for)
            os._exit(0)
        try:
            answer: tuple[str, Any] = ("ok", predictor.run_group(domain, key, payloads))
        except Exception as exc:
            answer = ("error", exc)
        _send(conn, answer)


def _send(conn: Connection, answer: tuple[str, Any]) -> None:
    try:
        conn.send(answer)
    except (EOFError, OSError):
        pass
    except Exception as exc:  # an exception that does not pickle: its text travels instead
        conn.send(("error", RuntimeError(f"{type(answer[1]).__name__}: {answer[1]} (pickling failed: {exc})")))


class ComputeProcess:
    """One spawned child that loads the settings' bundles and runs groups for the parent's compute thread."""

    def __init__(self, settings: Settings):
        self._settings_json = settings.model_copy(update={"compute": "thread"}).model_dump_json()
        # planned once, from the mask the parent had before any pinning: a child started again after a death gets
        # the same CPUs (the serving parent, pinned by service.server, no longer sees them in its own mask)
        self.cpu_split: CpuSplit | None = plan_split(settings.pin_cpus, settings.compute, settings.torch_threads,
                                                     available_cpus(), cpu_quota())
        self._proc: BaseProcess | None = None
        self._conn: Connection | None = None
        self._lock = threading.Lock()  # one group at a time on the pipe
        self.starts = 0

    def _ensure(self) -> Connection:
        if self._conn is not None:
            return self._conn
        ctx = multiprocessing.get_context("spawn")
        here, there = ctx.Pipe(duplex=True)
        cpus = self.cpu_split.compute_cpus if self.cpu_split is not None else None
        proc = ctx.Process(target=_child_main, args=(there, self._settings_json, cpus), name="cuae-compute",
                           daemon=True)
        proc.start()
        there.close()
        self.starts += 1
        self._proc, self._conn = proc, here
        try:
            status, error = here.recv()
        except (EOFError, OSError) as exc:
            self.close()
            raise RuntimeError("the compute process exited while loading the bundles") from exc
        if status == "error":
            self.close()
            raise error
        return here

    def start(self) -> None:
        """Start the child and load its bundles (raises what loading raised there, e.g. BundleError)."""
        with self._lock:
            self._ensure()

    def run(self, domain: str, key: str, payloads: list[Any]) -> list[Any]:
        """Run one group in the child (blocking: called on the parent's single compute thread)."""
        with self._lock:
            conn = self._ensure()
            try:
                conn.send((domain, key, payloads))
                status, value = conn.recv()
            except (EOFError, OSError) as exc:
                log.error("the compute process died; it is started again for the next batch")
                self.close()
                raise ModelNotReady("the compute process died while running this batch; retry") from exc
        if status == "error":
            raise value
        return value

    def pid(self) -> int | None:
        """The child's process id (None when none runs)."""
        return self._proc.pid if self._proc is not None and self._proc.is_alive() else None

    def close(self) -> None:
        """Close the pipe (the child exits on its own) and reap the child."""
        conn, proc = self._conn, self._proc
        self._conn = self._proc = None
        if conn is not None:
            conn.close()
        if proc is not None:
            proc.join(STOP_WAIT_S)
            if proc.is_alive():
                proc.kill()
                proc.join()
