"""The only code generator for the committed gRPC stubs: `python proto/generate.py [--out DIR]`.

Runs grpc_tools.protoc on every proto/cuae_proto/**/*.proto with -I proto, so that the path of a .proto under -I
equals its Python import path (`cuae_proto.v1.predictor_pb2`) and the generated stubs import each other by package.
Writes *_pb2.py, *_pb2.pyi and *_pb2_grpc.py next to the .proto (or under --out, used by the freshness test).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

PROTO_ROOT = Path(__file__).resolve().parent


def proto_files() -> list[Path]:
    return sorted((PROTO_ROOT / "cuae_proto").rglob("*.proto"))


def generate(out_dir: Path) -> list[Path]:
    """Generate the stubs of every .proto into `out_dir`; return the generated files."""
    import grpc_tools
    from grpc_tools import protoc

    out_dir.mkdir(parents=True, exist_ok=True)
    well_known = Path(grpc_tools.__file__).parent / "_proto"
    rels = [str(p.relative_to(PROTO_ROOT)) for p in proto_files()]
    args = [
        "grpc_tools.protoc",
        f"-I{PROTO_ROOT}",
        f"-I{well_known}",
        f"--python_out={out_dir}",
        f"--pyi_out={out_dir}",
        f"--grpc_python_out={out_dir}",
        *rels,
    ]
    code = protoc.main(args)
    if code != 0:
        raise RuntimeError(f"protoc failed with exit code {code} on {rels}")
    return sorted(p for p in out_dir.rglob("*_pb2*.py*") if p.is_file())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=PROTO_ROOT, help="output root (default: next to the .proto)")
    args = parser.parse_args(argv)
    for path in generate(args.out):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
