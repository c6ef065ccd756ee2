"""Regenerate generated/<model>/ for every model in codegen/models/.

    python codegen/generate.py [--model NAME ...] [--out generated]

A thin wrapper, kept for the build script (`cargo build --features regen`)
and for use without installing: it runs

    kestrel-codegen generate codegen/models --out generated [--model NAME ...]

the command of the `kestrel-codegen` package in this folder
(`pip install ./codegen`; see codegen/README.md), from this folder.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from kestrel_codegen.cli import main as cli  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", action="append", default=[], help="only these models (default: all)")
    parser.add_argument("--out", type=Path, default=HERE.parent / "generated")
    args = parser.parse_args()
    models = [arg for name in args.model for arg in ("--model", name)]
    return cli(["generate", str(HERE / "models"), "--out", str(args.out), *models])


if __name__ == "__main__":
    sys.exit(main())
