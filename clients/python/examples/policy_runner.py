"""A policy-runner loop with Best-of-N action selection (report Sec. 4.7).

Each control step, a toy Gaussian policy proposes M candidate action chunks in the unified
28-d layout (report Sec. 3.2); the runner sends them with the current camera frame (the
request's ``initial_frame``) to ``Selection.SelectAction`` and executes the chunk the server
picks. A real runner would grab the frame from its camera and send the chunk to its robot; here
the "robot" simply reaches the chunk's last configuration and the frame is synthetic.

The policy asks the server about the robot first (``Embodiments.DescribeRobot``): it starts
in the middle of every arm joint's range, moves toward a goal inside the ranges and keeps every
sample within the joint limits the server reports, so its chunks are valid for the robot it
names (gripper slots are openings in [0, 1]; unused slots stay 0).

When the server cannot select (UNIMPLEMENTED: its build lacks the component; UNAVAILABLE:
it is down, or it was started without a world model or evaluator; RESOURCE_EXHAUSTED or
DEADLINE_EXCEEDED: busy or slow), the runner says so and executes the policy's own first
sample, the action it would have taken without pelican, so the robot never waits on the
service. ``--require-selection`` turns that fallback into an error exit.

    python examples/policy_runner.py --addr 127.0.0.1:50051 --steps 10 --candidates 8

Exit codes: 0 done (with or without selection), 2 selection required but not possible,
3 server unavailable (for ``--max-unavailable`` consecutive steps, or when describing the
robot), 4 the server refused a request (the message says which field).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from pelican_client import (
    Camera,
    Checklist,
    DeadlineExceeded,
    NotFound,
    PelicanClient,
    PelicanError,
    ResourceExhausted,
    Softmax,
    TopK,
    Unavailable,
    Unimplemented,
)

UNIFIED_WIDTH = 28
# Left side of the unified layout: arm joints 0..6, gripper opening at slot 7.
LEFT_ARM = slice(0, 7)
LEFT_GRIPPER = 7
# Gripper slots of the two sides (openings in [0, 1], whatever the gripper's URDF units).
GRIPPER_SLOTS = (7, 21)
# Distance kept from a joint limit, in radians or metres.
LIMIT_MARGIN = 1e-3

EXIT_UNIMPLEMENTED = 2
EXIT_UNAVAILABLE = 3
EXIT_REFUSED = 4


@dataclass(frozen=True)
class Limits:
    """Per unified slot: the range a value may take and whether the robot uses the slot."""

    lower: np.ndarray
    upper: np.ndarray
    used: np.ndarray
    arm: np.ndarray  # arm joint slots (not grippers)
    grippers: np.ndarray

    @staticmethod
    def unbounded_left_arm() -> "Limits":
        """No robot description: the left arm and gripper, unlimited (the old toy policy)."""
        lower, upper = np.full(UNIFIED_WIDTH, -np.inf), np.full(UNIFIED_WIDTH, np.inf)
        used = np.zeros(UNIFIED_WIDTH, dtype=bool)
        used[: LEFT_GRIPPER + 1] = True
        lower[LEFT_GRIPPER], upper[LEFT_GRIPPER] = 0.0, 1.0
        return Limits(lower, upper, used, np.arange(7), np.array([LEFT_GRIPPER]))

    @staticmethod
    def of_robot(robot) -> "Limits":
        """From ``describe_robot``: URDF limits of every arm joint (less a small margin),
        [0, 1] for gripper openings, 0 for unused slots."""
        lower, upper = np.zeros(UNIFIED_WIDTH), np.zeros(UNIFIED_WIDTH)
        used = np.array(robot.unified_slot_mask, dtype=bool)
        for joint in robot.joints:
            slot = joint.unified_slot
            if slot >= UNIFIED_WIDTH or slot in GRIPPER_SLOTS:
                continue
            if joint.unlimited:
                lower[slot], upper[slot] = -np.pi, np.pi
            else:
                lower[slot] = joint.lower + LIMIT_MARGIN
                upper[slot] = joint.upper - LIMIT_MARGIN
        for slot in GRIPPER_SLOTS:
            if used[slot]:
                lower[slot], upper[slot] = 0.0, 1.0
        arm = np.array([i for i in range(UNIFIED_WIDTH) if used[i] and i not in GRIPPER_SLOTS])
        grippers = np.array([i for i in GRIPPER_SLOTS if used[i]], dtype=int)
        return Limits(lower, upper, used, arm, grippers)

    def clip(self, values: np.ndarray) -> np.ndarray:
        out = np.clip(values, self.lower, self.upper)
        out[..., ~self.used] = 0.0
        return out

    def start(self) -> np.ndarray:
        """Every arm joint in the middle of its range, grippers open."""
        state = np.zeros(UNIFIED_WIDTH)
        finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        state[finite] = (self.lower[finite] + self.upper[finite]) / 2.0
        state[self.grippers] = 1.0
        return self.clip(state)

    def goal(self, rng: np.random.Generator) -> np.ndarray:
        """A configuration well inside the limits (25-75 % of each arm joint's range)."""
        goal = self.start()
        finite = np.isfinite(self.lower) & np.isfinite(self.upper)
        t = rng.uniform(0.25, 0.75, UNIFIED_WIDTH)
        goal[finite] = self.lower[finite] + t[finite] * (self.upper[finite] - self.lower[finite])
        goal[self.grippers] = 1.0
        return self.clip(goal)


@dataclass
class GaussianPolicy:
    """A toy stochastic policy: chunks drift from the current arm configuration toward a goal,
    with Gaussian noise accumulated along the chunk so every sample is a smooth path, kept
    within the robot's limits."""

    goal: np.ndarray
    rows: int
    step_size: float
    noise: float
    rng: np.random.Generator
    limits: Limits | None = None

    def sample(self, state: np.ndarray, count: int) -> list[np.ndarray]:
        limits = self.limits or Limits.unbounded_left_arm()
        arm, grippers = limits.arm, limits.grippers
        chunks = []
        for _ in range(count):
            chunk = np.repeat(state[None, :], self.rows, axis=0)
            direction = self.goal[arm] - state[arm]
            progress = np.linspace(0.0, self.step_size, self.rows)[:, None]
            jitter = np.cumsum(self.rng.normal(0.0, self.noise, (self.rows, len(arm))), axis=0)
            jitter[0] = 0.0  # row 0 is the current configuration, exactly
            chunk[:, arm] = state[arm] + progress * direction + jitter
            for slot in grippers:
                gripper = state[slot] + np.cumsum(self.rng.normal(0.0, 0.05, self.rows))
                gripper[0] = state[slot]
                chunk[:, slot] = gripper
            chunk[1:] = limits.clip(chunk[1:])
            chunks.append(chunk)
        return chunks


def synthetic_frame(camera: Camera, step: int) -> np.ndarray:
    """Stands in for a camera frame: a gradient that changes with the step."""
    ys = np.linspace(0, 255, camera.height, dtype=np.float64)[:, None]
    xs = np.linspace(0, 255, camera.width, dtype=np.float64)[None, :]
    frame = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
    frame[..., 0] = ys.astype(np.uint8).repeat(camera.width, axis=1)
    frame[..., 1] = xs.astype(np.uint8).repeat(camera.height, axis=0)
    frame[..., 2] = (step * 17) % 256
    return frame


def default_camera(width: int, height: int) -> Camera:
    """A camera 1.2 m in front of the robot base at 0.5 m height, looking back at it."""
    # Rows of the reference-to-camera rotation (right-handed, OpenCV axes): camera x (right) =
    # world +y, camera y (down) = world -z, camera z (forward) = world -x.
    rotation = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])
    position = np.array([1.2, 0.0, 0.5])
    t_cam = np.eye(4)
    t_cam[:3, :3] = rotation
    t_cam[:3, 3] = -rotation @ position
    focal = 0.9 * width
    return Camera(
        fx=focal, fy=focal, cx=width / 2, cy=height / 2, width=width, height=height, t_cam=t_cam
    )


def parse_rule(text: str):
    if text == "argmax":
        return "argmax"
    kind, _, value = text.partition(":")
    if kind == "softmax" and value:
        return Softmax(float(value))
    if kind == "topk" and value:
        return TopK(int(value))
    raise argparse.ArgumentTypeError(f"rule must be argmax, softmax:T or topk:K, got {text!r}")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--addr", default="127.0.0.1:50051", help="pelican server host:port")
    parser.add_argument("--robot", default="franka_panda", help="registry name of the robot")
    parser.add_argument(
        "--camera-name", help="a registry camera of the robot instead of the built-in one"
    )
    # Defaults fit the embedded default (`pelican serve` on models/demo): its world model was
    # trained on 64 x 64 frames of one task.
    parser.add_argument("--width", type=int, default=64, help="camera frame width in pixels")
    parser.add_argument("--height", type=int, default=64, help="camera frame height in pixels")
    parser.add_argument(
        "--instruction",
        default="put the red cube on the plate",
        help="task instruction (the demo world model knows this one task)",
    )
    parser.add_argument("--steps", type=int, default=5, help="control steps to run")
    parser.add_argument("--candidates", type=int, default=8, help="chunks sampled per step (M)")
    parser.add_argument(
        "--chunk-rows", type=int, default=9, help="rows per chunk, incl. the current one"
    )
    parser.add_argument("--noise", type=float, default=0.02, help="policy noise in rad per row")
    parser.add_argument(
        "--lambda", dest="lambda_", type=float, default=None, help="progress weight in the utility"
    )
    parser.add_argument(
        "--rule", type=parse_rule, default="argmax", help="argmax, softmax:T or topk:K"
    )
    parser.add_argument(
        "--budget-ms", type=int, default=0, help="anytime budget per step (0 = wait for all)"
    )
    parser.add_argument(
        "--timeout", type=float, default=10.0, help="deadline of each call in seconds"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--max-unavailable",
        type=int,
        default=3,
        help="consecutive UNAVAILABLE steps before giving up",
    )
    parser.add_argument(
        "--require-selection",
        action="store_true",
        help="exit 2 instead of falling back when the server cannot select",
    )
    args = parser.parse_args(argv)
    for name in ("steps", "candidates", "chunk_rows", "width", "height", "max_unavailable"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    rng = np.random.default_rng(args.seed)
    camera = default_camera(args.width, args.height)
    camera_spec = args.camera_name or camera
    checklist = Checklist(
        success_criteria=[
            "the red cube is lifted above the table",
            "the cube is inside the gripper",
        ],
        failure_modes=["the cube is pushed off the table", "the gripper closes on nothing"],
    )

    selected = fallback = unavailable_streak = 0
    reported: set[str] = set()

    def report_once(kind: str, text: str) -> None:
        if kind not in reported:
            reported.add(kind)
            print(text, flush=True)

    with PelicanClient(args.addr, timeout=args.timeout) as client:
        described = describe(client, args)
        if described is None:
            return EXIT_UNAVAILABLE
        limits, robot = described
        if args.camera_name:
            # The first frame must have the registry camera's size.
            registry = robot.default_cameras.get(args.camera_name)
            if isinstance(registry, Camera):
                camera = registry
        state = limits.start()
        policy = GaussianPolicy(
            goal=limits.goal(rng),
            rows=args.chunk_rows,
            step_size=0.25,
            noise=args.noise,
            rng=rng,
            limits=limits,
        )
        start = state.copy()
        for step in range(args.steps):
            chunks = policy.sample(state, args.candidates)
            initial_frame = synthetic_frame(camera, step)
            chosen = 0
            try:
                result = client.select_action(
                    initial_frame,
                    args.instruction,
                    args.robot,
                    camera_spec,
                    chunks,
                    checklist=checklist,
                    lambda_=args.lambda_,
                    rule=args.rule,
                    budget_ms=args.budget_ms,
                    seed=args.seed + step,
                )
                chosen = result.chosen_index
                selected += 1
                unavailable_streak = 0
                best = result.candidates[chosen].scores
                print(
                    f"step {step}: chose candidate {chosen} of {len(chunks)} "
                    f"(u={best.u:.3f}, q={best.q:.3f}) finished {result.finished_candidates}, "
                    f"{result.timings.total_ms:.0f} ms{' (cached)' if result.from_cache else ''}",
                    flush=True,
                )
            except (Unimplemented, Unavailable) as error:
                # UNAVAILABLE saying "is not loaded" is permanent for this server, like
                # UNIMPLEMENTED; any other UNAVAILABLE means the server is down or restarting.
                server_down = isinstance(error, Unavailable) and "is not loaded" not in error.message
                if server_down:
                    unavailable_streak += 1
                    print(
                        f"step {step}: server at {args.addr} UNAVAILABLE ({error.message}); "
                        "executing the policy's first sample",
                        flush=True,
                    )
                    if unavailable_streak >= args.max_unavailable:
                        print(
                            f"error: the server was UNAVAILABLE for {unavailable_streak} "
                            f"consecutive steps; is `pelican serve --addr {args.addr}` running?",
                            file=sys.stderr,
                        )
                        return EXIT_UNAVAILABLE
                else:
                    code = "UNIMPLEMENTED" if isinstance(error, Unimplemented) else "UNAVAILABLE"
                    if args.require_selection:
                        print(
                            f"error: the server at {args.addr} cannot select actions "
                            f"({code}): {error.message}",
                            file=sys.stderr,
                        )
                        return EXIT_UNIMPLEMENTED
                    report_once(
                        "cannot-select",
                        (
                            f"note: the server at {args.addr} cannot select actions ({code}): "
                            f"{error.message}. Executing the policy's first sample each step "
                            "instead."
                        ),
                    )
                fallback += 1
            except ResourceExhausted as error:
                wait = error.retry_after_s or 0.0
                print(
                    f"step {step}: server busy (RESOURCE_EXHAUSTED: {error.message}); executing "
                    f"the policy's first sample, next request in {wait:.1f} s",
                    flush=True,
                )
                fallback += 1
                time.sleep(min(wait, args.timeout))
            except DeadlineExceeded:
                print(
                    f"step {step}: no answer within {args.timeout} s (DEADLINE_EXCEEDED); "
                    "executing the policy's first sample",
                    flush=True,
                )
                fallback += 1
            except PelicanError as error:
                # Anything else the server refused (e.g. INVALID_ARGUMENT): say what and stop.
                print(f"error: step {step}: {error}", file=sys.stderr)
                return EXIT_REFUSED
            state = chunks[chosen][-1].copy()  # the simulated robot reaches the chunk's end

    arm = limits.arm
    moved = float(np.linalg.norm(state[arm] - start[arm]))
    print(
        f"done: {args.steps} steps, {selected} selected by the server, "
        f"{fallback} policy fallbacks; the arm moved {moved:.3f} rad from its start; "
        f"final arm configuration {np.round(state[arm], 3).tolist()}"
    )
    return 0


def describe(client: PelicanClient, args: argparse.Namespace):
    """The robot's limits and description from the server; ``None`` (with a message) when it
    cannot say."""
    try:
        robot = client.describe_robot(args.robot)
    except NotFound as error:
        print(f"error: the server does not know robot {args.robot!r}: {error.message}",
              file=sys.stderr)
        return None
    except Unavailable as error:
        print(
            f"error: the server at {args.addr} is UNAVAILABLE ({error.message}); is "
            f"`pelican serve --addr {args.addr}` running?",
            file=sys.stderr,
        )
        return None
    except DeadlineExceeded:
        print(f"error: no answer from {args.addr} within {args.timeout} s", file=sys.stderr)
        return None
    limits = Limits.of_robot(robot)
    print(
        f"robot {robot.name}: {len(limits.arm)} arm joints, {len(limits.grippers)} gripper(s); "
        "chunks stay within its joint limits",
        flush=True,
    )
    return limits, robot


if __name__ == "__main__":
    sys.exit(main())
