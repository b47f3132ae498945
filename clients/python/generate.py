"""Generates the pelican.v1 Python stubs from ``proto/`` with grpcio-tools.

The stubs live in ``src/pelican_client/v1/`` and are committed so that ``pip install`` needs no
code generator; this script is the only way they are made, and ``--check`` proves that the
committed files are exactly what the pinned grpcio-tools produces from the current protos.

    python generate.py           # (re)write src/pelican_client/v1/*_pb2*.py{,i}
    python generate.py --check   # exit 1 and list the differences when they are stale

protoc writes imports as ``from pelican.v1 import common_pb2``; they (and the module names
passed to the descriptor builder) are rewritten to ``from pelican_client.v1 import common_pb2``
so the stubs live inside the package instead of claiming a top-level ``pelican`` package.
The proto file names registered in the descriptor pool stay ``pelican/v1/*.proto``, the names
the server's reflection service reports.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parent.parent
PROTO_ROOT = REPO_ROOT / "proto"
PROTO_PACKAGE_DIR = PROTO_ROOT / "pelican" / "v1"
OUTPUT_DIR = HERE / "src" / "pelican_client" / "v1"

# Suffixes of the files protoc writes for one .proto; anything else in OUTPUT_DIR is hand-written.
GENERATED_SUFFIXES = ("_pb2.py", "_pb2.pyi", "_pb2_grpc.py")
# `pelican.v1.common_pb2` / `pelican/v1/common_pb2_grpc.py`: Python module names and paths of
# the stubs (never the `pelican/v1/*.proto` file names, which end in `.proto`).
MODULE_NAME = re.compile(r"\bpelican([./])v1\1(\w+_pb2)")
IMPORT_FROM = "from pelican.v1 import "
IMPORT_TO = "from pelican_client.v1 import "


def proto_files() -> list[Path]:
    files = sorted(PROTO_PACKAGE_DIR.glob("*.proto"))
    if not files:
        raise SystemExit(f"no .proto files under {PROTO_PACKAGE_DIR}")
    return files


def run_protoc(out_dir: Path) -> None:
    """Runs the protoc bundled with grpcio-tools; no system protoc is needed."""
    from grpc_tools import protoc  # imported here so --help works without grpcio-tools

    args = [
        "grpc_tools.protoc",
        f"--proto_path={PROTO_ROOT}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        *(str(p.relative_to(PROTO_ROOT)) for p in proto_files()),
    ]
    code = protoc.main(args)
    if code != 0:
        raise SystemExit(f"protoc failed with exit code {code}")


def rewrite_imports(text: str) -> str:
    """Moves the stubs' module names from `pelican.v1` into `pelican_client.v1`."""
    text = text.replace(IMPORT_FROM, IMPORT_TO)
    return MODULE_NAME.sub(lambda m: f"pelican_client{m[1]}v1{m[1]}{m[2]}", text)


def generate() -> dict[str, str]:
    """Returns file name -> contents of every generated stub."""
    with tempfile.TemporaryDirectory(prefix="pelican-stubs-") as tmp:
        out = Path(tmp)
        run_protoc(out)
        produced = out / "pelican" / "v1"
        result = {}
        for path in sorted(produced.iterdir()):
            if not path.name.endswith(GENERATED_SUFFIXES):
                raise SystemExit(f"protoc wrote an unexpected file {path.name}")
            result[path.name] = rewrite_imports(path.read_text(encoding="utf-8"))
        return result


def committed() -> dict[str, str]:
    if not OUTPUT_DIR.is_dir():
        return {}
    return {
        p.name: p.read_text(encoding="utf-8")
        for p in sorted(OUTPUT_DIR.iterdir())
        if p.is_file() and p.name.endswith(GENERATED_SUFFIXES)
    }


def differences(fresh: dict[str, str], current: dict[str, str]) -> list[str]:
    problems = []
    for name in sorted(set(fresh) | set(current)):
        if name not in current:
            problems.append(f"missing: {name}")
        elif name not in fresh:
            problems.append(f"stale (no longer generated): {name}")
        elif fresh[name] != current[name]:
            diff = difflib.unified_diff(
                current[name].splitlines(keepends=True),
                fresh[name].splitlines(keepends=True),
                fromfile=f"committed/{name}",
                tofile=f"generated/{name}",
                n=1,
            )
            problems.append(f"differs: {name}\n" + "".join(list(diff)[:40]))
    return problems


def write(fresh: dict[str, str]) -> None:
    OUTPUT_DIR.mkdir(parents=True, exist_ok=True)
    for name in committed():
        if name not in fresh:
            (OUTPUT_DIR / name).unlink()
    for name, text in fresh.items():
        (OUTPUT_DIR / name).write_text(text, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check",
        action="store_true",
        help="do not write; exit 1 when the committed stubs differ from freshly generated ones",
    )
    args = parser.parse_args(argv)
    fresh = generate()
    if args.check:
        problems = differences(fresh, committed())
        if problems:
            print("generated stubs are out of date (run `python generate.py`):", file=sys.stderr)
            for problem in problems:
                print(problem, file=sys.stderr)
            return 1
        print(f"stubs up to date: {len(fresh)} files in {OUTPUT_DIR.relative_to(HERE)}")
        return 0
    write(fresh)
    print(f"wrote {len(fresh)} files to {OUTPUT_DIR.relative_to(HERE)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
