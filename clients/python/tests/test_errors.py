"""Status -> exception mapping of ``from_rpc_error``, on errors shaped like grpcio's."""

from __future__ import annotations

import grpc
import pytest

from pelican_client import errors


class StatusError(grpc.RpcError):
    """The ``grpc.Call`` surface that grpcio's raised errors have."""

    def __init__(self, code, details, trailing=()):
        self._code, self._details, self._trailing = code, details, tuple(trailing)

    def code(self):
        return self._code

    def details(self):
        return self._details

    def trailing_metadata(self):
        return self._trailing


@pytest.mark.parametrize(
    "code, kind",
    [
        (grpc.StatusCode.INVALID_ARGUMENT, errors.InvalidArgument),
        (grpc.StatusCode.NOT_FOUND, errors.NotFound),
        (grpc.StatusCode.UNIMPLEMENTED, errors.Unimplemented),
        (grpc.StatusCode.UNAVAILABLE, errors.Unavailable),
        (grpc.StatusCode.DEADLINE_EXCEEDED, errors.DeadlineExceeded),
        (grpc.StatusCode.CANCELLED, errors.Cancelled),
        (grpc.StatusCode.INTERNAL, errors.Internal),
        (grpc.StatusCode.RESOURCE_EXHAUSTED, errors.ResourceExhausted),
        (grpc.StatusCode.PERMISSION_DENIED, errors.PelicanError),
    ],
)
def test_each_code_has_its_exception(code, kind):
    error = errors.from_rpc_error(StatusError(code, "why"), "pelican.v1.X/Y")
    assert type(error) is kind
    assert (error.code, error.message, error.method) == (code, "why", "pelican.v1.X/Y")
    assert str(error) == f"pelican.v1.X/Y failed with {code.name}: why"


@pytest.mark.parametrize(
    "trailing, seconds",
    [
        ((("retry-after", "2"),), 2.0),
        ((("Retry-After", b"3"),), 3.0),
        ((("retry-after", "soon"),), None),
        ((("other", "1"),), None),
        ((), None),
    ],
)
def test_retry_after_hint(trailing, seconds):
    error = errors.from_rpc_error(
        StatusError(grpc.StatusCode.RESOURCE_EXHAUSTED, "queue full", trailing), "m"
    )
    assert isinstance(error, errors.ResourceExhausted)
    assert error.retry_after_s == seconds


def test_cancelled_after_the_deadline_is_deadline_exceeded():
    timeout = StatusError(grpc.StatusCode.CANCELLED, "Timeout expired")
    late = errors.from_rpc_error(timeout, "m", deadline_passed=True)
    assert isinstance(late, errors.DeadlineExceeded)
    assert late.code == grpc.StatusCode.DEADLINE_EXCEEDED
    assert "Timeout expired" in late.message
    assert isinstance(errors.from_rpc_error(timeout, "m", deadline_passed=False), errors.Cancelled)
