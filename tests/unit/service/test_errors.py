"""service.errors: one table per transport."""

import grpc
import pytest

from service.errors import (
    DeadlineExpired,
    InvalidRequest,
    ModelNotLoaded,
    ModelNotReady,
    Overloaded,
    RequestCancelled,
    grpc_code,
    http_status,
)


@pytest.mark.parametrize(
    ("exc", "code", "status"),
    [
        (InvalidRequest("scene.agents", "no agents"), grpc.StatusCode.INVALID_ARGUMENT, 422),
        (ModelNotReady("warming up"), grpc.StatusCode.UNAVAILABLE, 503),
        (ModelNotLoaded("no image bundle"), grpc.StatusCode.UNIMPLEMENTED, 404),
        (Overloaded("full"), grpc.StatusCode.RESOURCE_EXHAUSTED, 429),
        (DeadlineExpired("late"), grpc.StatusCode.DEADLINE_EXCEEDED, 504),
        (RequestCancelled("gone"), grpc.StatusCode.CANCELLED, 499),
        (RuntimeError("bug"), grpc.StatusCode.INTERNAL, 500),
    ],
)
def test_status_tables(exc, code, status):
    assert grpc_code(exc) == code and http_status(exc) == status


def test_invalid_request_message_starts_with_the_field():
    exc = InvalidRequest("scene.agents[2].x_m", "not finite")
    assert str(exc) == "scene.agents[2].x_m: not finite" and exc.field == "scene.agents[2].x_m"


def test_invalid_request_survives_pickling_with_its_field():
    import pickle

    from service.errors import InvalidRequest

    err = pickle.loads(pickle.dumps(InvalidRequest("scene.agents[0].x_m", "not finite")))
    assert isinstance(err, InvalidRequest) and err.field == "scene.agents[0].x_m" and err.problem == "not finite"
    assert str(err) == "scene.agents[0].x_m: not finite"
