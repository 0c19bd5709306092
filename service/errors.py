"""Domain errors of the service and the single table per transport that maps them to gRPC codes and HTTP statuses.

Adapters never choose a status themselves: they raise one of these and `grpc_code` / `http_status` decide.
"""

from __future__ import annotations

import grpc

SHOWN_CHARS = 100  # echoed input values are cut to about this many characters
MAX_FIELD_CHARS = 200
MAX_PROBLEM_CHARS = 300


def shown(value: object, limit: int = SHOWN_CHARS) -> str:
    """repr(value) for an error message, cut to about `limit` characters with the full length said."""
    text = repr(value)
    if len(text) <= limit:
        return text
    size = f" ({len(value):,} characters)" if isinstance(value, str | bytes) else ""
    return f"{text[:limit]}...{size}"


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text):,} characters in all)"


class ServiceError(Exception):
    """Base of every error the service reports to a client."""


class InvalidRequest(ServiceError, ValueError):
    """Bad input; the message starts with the offending field, e.g. `scene.agents[2].states[0].x_m: not finite`."""

    def __init__(self, field: str, problem: str):
        field, problem = _clip(field, MAX_FIELD_CHARS), _clip(problem, MAX_PROBLEM_CHARS)  # never echo unbounded
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem

    def __reduce__(self):  # travels pickled from a compute process (service.compute_process)
        return (type(self), (self.field, self.problem))


class ModelNotReady(ServiceError, RuntimeError):
    """Warming up or draining: retry elsewhere or later."""


class ModelNotLoaded(ServiceError, LookupError):
    """The server was started without a bundle for this domain."""


class Overloaded(ServiceError):
    """The bounded queue is full."""


class DeadlineExpired(ServiceError):
    """The request's deadline passed before its batch was computed (dropped before compute)."""


class DeadlineUnmeetable(DeadlineExpired):
    """The request's deadline lies before the time its forward would end: refused at once, not queued."""


class PayloadTooLarge(ServiceError):
    """A request body beyond the transport's size limit (refused before it is parsed)."""


class RequestCancelled(ServiceError):
    """The client cancelled before compute."""


_GRPC_CODES: list[tuple[type[ServiceError], grpc.StatusCode]] = [
    (InvalidRequest, grpc.StatusCode.INVALID_ARGUMENT),
    (ModelNotReady, grpc.StatusCode.UNAVAILABLE),
    (ModelNotLoaded, grpc.StatusCode.UNIMPLEMENTED),
    (Overloaded, grpc.StatusCode.RESOURCE_EXHAUSTED),
    (PayloadTooLarge, grpc.StatusCode.RESOURCE_EXHAUSTED),
    (DeadlineExpired, grpc.StatusCode.DEADLINE_EXCEEDED),
    (RequestCancelled, grpc.StatusCode.CANCELLED),
]

_HTTP_STATUS: list[tuple[type[ServiceError], int]] = [
    (InvalidRequest, 422),
    (ModelNotReady, 503),
    (ModelNotLoaded, 404),
    (Overloaded, 429),
    (PayloadTooLarge, 413),
    (DeadlineExpired, 504),
    (RequestCancelled, 499),
]


def grpc_code(exc: BaseException) -> grpc.StatusCode:
    """The gRPC status for `exc` (INTERNAL for anything that is not a ServiceError)."""
    for cls, code in _GRPC_CODES:
        if isinstance(exc, cls):
            return code
    return grpc.StatusCode.INTERNAL


def http_status(exc: BaseException) -> int:
    """The HTTP status for `exc` (500 for anything that is not a ServiceError)."""
    for cls, status in _HTTP_STATUS:
        if isinstance(exc, cls):
            return status
    return 500
