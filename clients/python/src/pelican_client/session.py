"""Imagination sessions (``Imagination.Session``, report Sec. 4.8): a policy acts in the world
model chunk by chunk and sees the frames it imagines.

    with client.session(frame, "put the red cube on the plate", "franka_panda", camera) as s:
        step = s.step(chunk)          # [rows, 28]; row 0 is the current state
        step.frames                   # the chunk's rows - 1 predicted [H, W, 3] frames
        step = s.step(next_chunk, score=True)
        step.scores.scores.q, step.scores.dense_reward

Continuation rule: row 0 of every chunk after the first must equal the last row of the
previous chunk (:attr:`Session.state` holds it); the server refuses anything else with
INVALID_ARGUMENT. The frames of chunks c1..cn equal one ``generate_rollouts`` of the
concatenated chunk. Leaving the ``with`` block closes the session; an exception inside it
cancels the call, and the server frees the session at once.
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass
from typing import Iterator, Optional

import grpc
import numpy as np

from pelican_client.errors import from_rpc_error
from pelican_client.images import images_from_proto
from pelican_client.inputs import ActionLayoutName, trajectory_to_proto
from pelican_client.results import (
    ModelVersion,
    Scores,
    StageTimings,
    model_from_proto,
    scores_from_proto,
    timings_from_proto,
)
from pelican_client.v1 import imagination_pb2

__all__ = ["Session", "SessionLimits", "SessionScores", "SessionStep", "SessionClosed"]

METHOD = "pelican.v1.Imagination/Session"


@dataclass(frozen=True)
class SessionLimits:
    """The limits the server applies to this session."""

    max_chunks: int
    #: Frames, the first frame included.
    max_frames: int
    max_rows_per_chunk: int
    idle_timeout_ms: int
    #: Working memory admitted for the session on the server, in bytes.
    memory_bytes: int


@dataclass(frozen=True)
class SessionScores:
    """The evaluator's judgement of the prefix so far and the dense reward over the scored
    prefixes, R = sum_j gamma^(j-1) a_j (p_j - p_(j-1)) + beta a_J q (report Sec. 4.8)."""

    scores: Scores
    prefix_frames: int
    dense_reward: float
    scored_prefixes: int
    lambda_: float
    tau_succ: float


@dataclass(frozen=True)
class SessionStep:
    """One chunk's answer."""

    chunk_index: int
    #: The chunk's predicted frames, one per row after row 0.
    frames: list[np.ndarray]
    #: Index of ``frames[0]`` in the session's video (frame 0 is the first frame).
    first_frame_index: int
    scores: Optional[SessionScores]
    timings: StageTimings


@dataclass(frozen=True)
class SessionClosed:
    chunks: int
    #: Frames held at the end, the first frame included.
    frames: int


def _scores_from_proto(message: imagination_pb2.SessionScores) -> SessionScores:
    return SessionScores(
        scores=scores_from_proto(message.scores),
        prefix_frames=message.prefix_frames,
        dense_reward=message.dense_reward,
        scored_prefixes=message.scored_prefixes,
        lambda_=getattr(message, "lambda"),  # a Python keyword as a field name
        tau_succ=message.tau_succ,
    )


class Session:
    """One open imagination session; made by :meth:`PelicanClient.session`.

    ``frames`` holds the first frame and every frame imagined so far; ``state`` the last row of
    the last chunk sent (the row the next chunk must start from), ``None`` before the first.
    """

    def __init__(
        self,
        stub_call,
        open_message: imagination_pb2.SessionOpen,
        first_frame: np.ndarray,
        *,
        timeout: float,
        metadata: tuple,
        layout: ActionLayoutName = "unified",
    ) -> None:
        self._requests: "queue.Queue[Optional[imagination_pb2.SessionRequest]]" = queue.Queue()
        self._deadline = timeout
        self._started = time.monotonic()
        self._layout = layout
        self._call = stub_call(self._outgoing(), timeout=timeout, metadata=metadata)
        self._closed = False
        self.frames: list[np.ndarray] = [np.asarray(first_frame)]
        self.state: Optional[np.ndarray] = None
        opened = self._exchange(imagination_pb2.SessionRequest(open=open_message), "opened")
        limits = opened.limits
        self.limits = SessionLimits(
            max_chunks=limits.max_chunks,
            max_frames=limits.max_frames,
            max_rows_per_chunk=limits.max_rows_per_chunk,
            idle_timeout_ms=limits.idle_timeout_ms,
            memory_bytes=limits.memory_bytes,
        )
        self.models: list[ModelVersion] = [model_from_proto(m) for m in opened.models]

    def _outgoing(self) -> Iterator[imagination_pb2.SessionRequest]:
        while True:
            message = self._requests.get()
            if message is None:
                return
            yield message

    def _exchange(self, request: imagination_pb2.SessionRequest, kind: str):
        if self._closed:
            raise RuntimeError("the session is closed")
        self._requests.put(request)
        try:
            response = next(self._call)
        except StopIteration:
            self._end()
            raise RuntimeError("the server ended the session without an answer") from None
        except grpc.RpcError as error:
            self._end()
            passed = time.monotonic() - self._started >= self._deadline
            raise from_rpc_error(error, METHOD, passed) from error
        if response.WhichOneof("kind") != kind:
            self._end()
            raise RuntimeError(f"expected `{kind}` from the server, got {response!r}")
        return getattr(response, kind)

    def _end(self) -> None:
        self._closed = True
        self._requests.put(None)

    def step(
        self,
        chunk: object,
        *,
        score: bool = False,
        clamp_to_limits: bool = False,
    ) -> SessionStep:
        """Sends one [rows, width] chunk (rows >= 2, row 0 the current state) and returns its
        predicted frames, and the evaluator's scores of the prefix when ``score`` (or the
        session's ``score_each_chunk``) asks."""
        actions = trajectory_to_proto("chunk", chunk, self._layout, clamp_to_limits)
        request = imagination_pb2.SessionRequest(
            chunk=imagination_pb2.SessionChunk(actions=actions, score=bool(score))
        )
        result = self._exchange(request, "chunk")
        frames = images_from_proto(result.frames)
        self.frames.extend(frames)
        self.state = np.asarray(chunk, dtype=np.float64)[-1].copy()
        return SessionStep(
            chunk_index=result.chunk_index,
            frames=frames,
            first_frame_index=result.first_frame_index,
            scores=_scores_from_proto(result.scores) if result.HasField("scores") else None,
            timings=timings_from_proto(result.timings),
        )

    def close(self) -> Optional[SessionClosed]:
        """Closes the session; ``None`` when it was already closed."""
        if self._closed:
            return None
        closed = self._exchange(
            imagination_pb2.SessionRequest(close=imagination_pb2.SessionClose()), "closed"
        )
        self._end()
        # The server ends the stream after `closed`.
        for _ in self._call:
            pass
        return SessionClosed(chunks=closed.chunks, frames=closed.frames)

    def cancel(self) -> None:
        """Abandons the session: the call is cancelled and the server frees it at once."""
        self._end()
        self._call.cancel()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.cancel()

