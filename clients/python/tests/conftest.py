"""A real ``pelican serve`` process for the tests, on a free loopback port.

The binary is ``$PELICAN_BIN`` (a relative path is taken from the repository root), by default
``target/debug/pelican``. A missing binary is an error, not a skip: these tests exist to prove
the client against the real server.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from pelican_client import PelicanClient

REPO_ROOT = Path(__file__).resolve().parents[3]
DEFAULT_BIN = "target/debug/pelican"
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 20.0


def pelican_bin() -> Path:
    path = Path(os.environ.get("PELICAN_BIN", DEFAULT_BIN))
    if not path.is_absolute():
        path = REPO_ROOT / path
    if not path.is_file() or not os.access(path, os.X_OK):
        raise FileNotFoundError(
            f"pelican server binary not found at {path}; build it (cargo build -p pelican-cli) "
            "or set PELICAN_BIN"
        )
    return path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """One ``pelican serve --addr 127.0.0.1:PORT`` child process with its log in a temp file."""

    def __init__(self, *serve_args: str, start_timeout_s: float = START_TIMEOUT_S) -> None:
        """``serve_args`` replace ``--no-default-models`` (e.g. none: the demo models)."""
        self.start_timeout_s = start_timeout_s
        self.binary = pelican_bin()
        self.serve_args = list(serve_args) if serve_args else ["--no-default-models"]
        self.log = tempfile.NamedTemporaryFile(prefix="pelican-serve-", suffix=".log", delete=False)
        self.process: subprocess.Popen | None = None
        self.port = 0

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def log_text(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def start(self, attempts: int = 3) -> "ServerProcess":
        for _ in range(attempts):
            self.port = free_port()
            self.process = subprocess.Popen(
                [str(self.binary), "serve", *self.serve_args, "--addr", self.target],
                stdout=self.log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
            )
            if self._wait_serving():
                return self
            if self.process.poll() is None:
                self.process.kill()
                self.process.wait()
                raise RuntimeError(
                    f"pelican did not report SERVING within {self.start_timeout_s} s:\n"
                    f"{self.log_text()}"
                )
            # It exited (most likely the port was taken in the meantime): try another port.
        raise RuntimeError(f"pelican failed to start {attempts} times:\n{self.log_text()}")

    def _wait_serving(self) -> bool:
        end = time.monotonic() + self.start_timeout_s
        with PelicanClient(self.target, timeout=1.0) as client:
            while time.monotonic() < end:
                if self.process.poll() is not None:
                    return False
                if client.wait_until_serving("", timeout=0.5):
                    return True
        return False

    def stop(self) -> int:
        """SIGTERM, then the exit code (the server drains in-flight calls and exits 0)."""
        assert self.process is not None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
        try:
            return self.process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired as late:
            self.process.kill()
            self.process.wait()
            raise AssertionError(
                f"pelican ignored SIGTERM for {STOP_TIMEOUT_S} s:\n{self.log_text()}"
            ) from late
        finally:
            self.log.close()


@pytest.fixture(scope="session")
def server():
    process = ServerProcess().start()
    yield process
    code = process.stop()
    assert code == 0, f"pelican exited with {code} after SIGTERM:\n{process.log_text()}"
    os.unlink(process.log.name)


@pytest.fixture()
def client(server):
    with PelicanClient(server.target, timeout=20.0) as c:
        yield c
