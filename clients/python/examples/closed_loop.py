"""A closed-loop policy acting inside the world model (report Sec. 4.8, "imagination").

The policy opens one imagination session (``Imagination.Session``) from a first frame and then,
chunk by chunk, looks at the frames the world model imagined for its last chunk and picks its
next one: it tries a few candidate directions for the arm, keeps moving in a direction while
the evaluator's progress estimate p of the imagined prefix rises (or, with ``--no-score``, while
the imagined frames keep changing), and turns to the next direction when it stalls. Every chunk
starts from the last row of the previous one (the session's continuation rule).

It is a toy: the point is the loop (frames in, next chunk out, the dense reward so far), not
the policy. A real policy would be a network reading ``session.frames``.

    python examples/closed_loop.py --addr 127.0.0.1:50051 --chunks 6 --chunk-rows 5

The defaults fit ``pelican serve`` on the embedded default models (a 64 x 64 pixel world model
of one task). Exit codes: 0 done, 3 server unavailable, 4 the server refused a request (the
message names the field and the limit), 5 the server cannot run sessions (UNIMPLEMENTED, or
UNAVAILABLE because no world model is loaded).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from policy_runner import Limits, default_camera, describe, synthetic_frame  # noqa: E402

from pelican_client import (  # noqa: E402
    Checklist,
    DeadlineExceeded,
    PelicanClient,
    PelicanError,
    Unavailable,
    Unimplemented,
)

EXIT_UNAVAILABLE = 3
EXIT_REFUSED = 4
EXIT_NO_SESSIONS = 5


def frame_change(frames: list[np.ndarray]) -> float:
    """Mean absolute change between the first and last of ``frames``, in [0, 1]."""
    first = frames[0].astype(np.float64)
    last = frames[-1].astype(np.float64)
    return float(np.mean(np.abs(last - first)) / 255.0)


class FeedbackPolicy:
    """Moves the arm along one of a few directions; keeps the direction while the feedback it
    reads from the imagined frames improves, else turns to the next one."""

    def __init__(self, limits: Limits, rows: int, step: float, rng: np.random.Generator) -> None:
        self.limits = limits
        self.rows = rows
        self.step = step
        arm = limits.arm
        directions = rng.normal(0.0, 1.0, (4, len(arm)))
        self.directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
        self.current = 0
        self.best: float | None = None

    def chunk(self, state: np.ndarray) -> np.ndarray:
        """A [rows, 28] chunk from ``state`` along the current direction, within the limits;
        row 0 is ``state`` exactly."""
        arm = self.limits.arm
        ramp = np.linspace(0.0, self.step, self.rows)[:, None]
        chunk = np.repeat(state[None, :], self.rows, axis=0)
        chunk[:, arm] = state[arm] + ramp * self.directions[self.current]
        chunk[1:] = self.limits.clip(chunk[1:])
        return chunk

    def observe(self, feedback: float) -> str:
        """Takes the feedback of the chunk just imagined; says what it does next."""
        if self.best is None or feedback > self.best:
            self.best = feedback
            return "keep direction"
        self.current = (self.current + 1) % len(self.directions)
        return f"turn to direction {self.current}"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--addr", default="127.0.0.1:50051", help="pelican server host:port")
    parser.add_argument("--robot", default="franka_panda", help="registry name of the robot")
    parser.add_argument("--width", type=int, default=64, help="camera frame width in pixels")
    parser.add_argument("--height", type=int, default=64, help="camera frame height in pixels")
    parser.add_argument(
        "--instruction",
        default="put the red cube on the plate",
        help="task instruction (the demo world model knows this one task)",
    )
    parser.add_argument("--chunks", type=int, default=6, help="chunks to imagine")
    parser.add_argument(
        "--chunk-rows", type=int, default=5, help="rows per chunk, incl. the current one"
    )
    parser.add_argument("--step", type=float, default=0.15, help="arm motion per chunk, rad")
    parser.add_argument(
        "--no-score",
        action="store_true",
        help="do not ask the evaluator; steer on how much the imagined frames change",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--timeout", type=float, default=120.0, help="session deadline, s")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rng = np.random.default_rng(args.seed)
    camera = default_camera(args.width, args.height)
    checklist = Checklist(
        success_criteria=["the red cube rests on the plate"],
        failure_modes=["the cube is pushed off the table"],
    )
    with PelicanClient(args.addr, timeout=args.timeout, stream_timeout=args.timeout) as client:
        described = describe(client, args)
        if described is None:
            return EXIT_UNAVAILABLE
        limits, _robot = described
        policy = FeedbackPolicy(limits, args.chunk_rows, args.step, rng)
        state = limits.start()
        score = not args.no_score
        try:
            with client.session(
                synthetic_frame(camera, 0),
                args.instruction,
                args.robot,
                camera,
                seed=args.seed,
                checklist=checklist,
                score_each_chunk=score,
            ) as session:
                print(
                    f"session open: up to {session.limits.max_chunks} chunks and "
                    f"{session.limits.max_frames} frames",
                    flush=True,
                )
                reward = None
                for k in range(args.chunks):
                    chunk = policy.chunk(state)
                    step = session.step(chunk)
                    if step.scores is not None:
                        s = step.scores
                        feedback = s.scores.p
                        reward = s.dense_reward
                        seen = (
                            f"p={s.scores.p:.3f} a={s.scores.a:.3f} q={s.scores.q:.3f} "
                            f"R={s.dense_reward:.3f}"
                        )
                    else:
                        feedback = frame_change(session.frames)
                        seen = f"frame change {feedback:.4f}"
                    decision = policy.observe(feedback)
                    print(
                        f"chunk {step.chunk_index}: {len(step.frames)} imagined frames "
                        f"(from frame {step.first_frame_index}), {seen}; {decision}",
                        flush=True,
                    )
                    # The next chunk starts where this one ended.
                    state = session.state
                closed = session.close()
        except (Unimplemented, Unavailable) as error:
            code = "UNIMPLEMENTED" if isinstance(error, Unimplemented) else "UNAVAILABLE"
            print(
                f"error: the server at {args.addr} cannot run imagination sessions ({code}): "
                f"{error.message}",
                file=sys.stderr,
            )
            return EXIT_NO_SESSIONS
        except DeadlineExceeded:
            print(f"error: the session took longer than {args.timeout} s", file=sys.stderr)
            return EXIT_UNAVAILABLE
        except PelicanError as error:
            print(f"error: {error}", file=sys.stderr)
            return EXIT_REFUSED
    summary = f"done: {closed.chunks} chunks, {closed.frames} frames imagined"
    if reward is not None:
        summary += f", dense reward {reward:.3f}"
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
