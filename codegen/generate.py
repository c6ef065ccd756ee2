"""Regenerate generated/<model>/ for every model in codegen/models/.

    python codegen/generate.py [--model NAME ...] [--out generated]

Each models/<name>.py defines MODEL (a kestrel_codegen.Model) and SOURCES
(extra files it reads, hashed into the manifest). The build script runs this
with `cargo build --features regen`.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from kestrel_codegen import emit  # noqa: E402


def load(path: Path):
    spec = importlib.util.spec_from_file_location(f"kestrel_models.{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if module.MODEL.name != path.stem:
        raise ValueError(f"{path}: MODEL.name is {module.MODEL.name!r}, the file must be named after it")
    return module


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", help="only these models (default: all)")
    parser.add_argument("--out", type=Path, default=HERE.parent / "generated")
    args = parser.parse_args()
    paths = sorted((HERE / "models").glob("*.py"))
    if args.model:
        unknown = set(args.model) - {p.stem for p in paths}
        if unknown:
            parser.error(f"unknown model(s) {sorted(unknown)}; have {[p.stem for p in paths]}")
        paths = [p for p in paths if p.stem in args.model]
    for path in paths:
        module = load(path)
        target = emit(module.MODEL, args.out, [path, *module.SOURCES])
        print(f"kestrel codegen: wrote {target}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
