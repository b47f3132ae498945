"""Errors the server answers with, as Python exceptions.

Every failed RPC raises a :class:`PelicanError` subclass chosen by the gRPC status code and
carrying the server's message verbatim: the server names the offending field and the limit
(``policies[1].estimated_success_rate: must be within [0, 1], got 1.5``) or the component that
is missing (``world model backend``), and that text is what a user needs to see.

Bad arguments caught on the client side, before anything is sent (wrong array shape or dtype),
raise :class:`ValueError` or :class:`TypeError` instead: they are programming errors in the
caller, not answers of the server.
"""

from __future__ import annotations

from typing import Optional

import grpc

__all__ = [
    "PelicanError",
    "InvalidArgument",
    "NotFound",
    "Unimplemented",
    "Unavailable",
    "ResourceExhausted",
    "DeadlineExceeded",
    "Cancelled",
    "Internal",
    "from_rpc_error",
]


class PelicanError(Exception):
    """A failed RPC: the gRPC status code, the server's message and the method called."""

    def __init__(self, code: grpc.StatusCode, message: str, method: str) -> None:
        self.code = code
        self.message = message
        self.method = method
        super().__init__(f"{method} failed with {code.name}: {message}")


class InvalidArgument(PelicanError):
    """INVALID_ARGUMENT: the request broke a documented limit; the message names the field."""


class NotFound(PelicanError):
    """NOT_FOUND: an unknown run id, robot or suite."""


class Unimplemented(PelicanError):
    """UNIMPLEMENTED: this server build lacks the component the RPC needs (named in the message)."""


class Unavailable(PelicanError):
    """UNAVAILABLE: the server cannot be reached, or a component is not loaded."""


class ResourceExhausted(PelicanError):
    """RESOURCE_EXHAUSTED: a queue is full. ``retry_after_s`` is the server's hint, when sent."""

    def __init__(
        self,
        code: grpc.StatusCode,
        message: str,
        method: str,
        retry_after_s: Optional[float] = None,
    ) -> None:
        super().__init__(code, message, method)
        self.retry_after_s = retry_after_s


class DeadlineExceeded(PelicanError):
    """DEADLINE_EXCEEDED: the call's timeout passed before the answer came."""


class Cancelled(PelicanError):
    """CANCELLED: the call or the run was cancelled."""


class Internal(PelicanError):
    """INTERNAL: a server bug; the details are in the server log."""


_BY_CODE: dict[grpc.StatusCode, type[PelicanError]] = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.UNIMPLEMENTED: Unimplemented,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: DeadlineExceeded,
    grpc.StatusCode.CANCELLED: Cancelled,
    grpc.StatusCode.INTERNAL: Internal,
}

RETRY_AFTER_KEY = "retry-after"


def _retry_after(error: grpc.RpcError) -> Optional[float]:
    """The ``retry-after`` trailer in seconds (the server rounds up to whole seconds)."""
    trailing = getattr(error, "trailing_metadata", None)
    if trailing is None:
        return None
    for key, value in trailing() or ():
        if key.lower() == RETRY_AFTER_KEY:
            text = value.decode() if isinstance(value, bytes) else value
            try:
                seconds = float(text)
            except ValueError:
                return None
            return seconds if seconds >= 0 else None
    return None


def from_rpc_error(
    error: grpc.RpcError, method: str, deadline_passed: bool = False
) -> PelicanError:
    """Converts a grpcio error (a ``grpc.Call``) into the matching :class:`PelicanError`.

    ``deadline_passed`` says the call's deadline had passed when it failed. tonic servers answer
    a ``grpc-timeout`` that expires on their side with CANCELLED "Timeout expired", which races
    with the client's own DEADLINE_EXCEEDED; the client never cancels a call it is still waiting
    for, so a CANCELLED after the deadline is reported as :class:`DeadlineExceeded`.
    """
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    message = (error.details() if hasattr(error, "details") else None) or ""
    if code == grpc.StatusCode.CANCELLED and deadline_passed:
        return DeadlineExceeded(
            grpc.StatusCode.DEADLINE_EXCEEDED,
            f"{message} (the server enforced the deadline)",
            method,
        )
    if code == grpc.StatusCode.RESOURCE_EXHAUSTED:
        return ResourceExhausted(code, message, method, _retry_after(error))
    return _BY_CODE.get(code, PelicanError)(code, message, method)
