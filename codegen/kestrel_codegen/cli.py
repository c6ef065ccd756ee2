"""The ``kestrel-codegen`` command.

    kestrel-codegen generate PATH [PATH ...] --out DIR [--model NAME ...]
    kestrel-codegen --version

Each PATH is a model file (``<name>.py``) or a folder, whose ``*.py`` not
starting with ``_`` are all models. A model file defines ``MODEL`` (a
`kestrel_codegen.Model` named after the file) and optionally ``SOURCES``, the
extra files it reads. Every model is written to ``DIR/<name>/``.

Exit status: 0 on success, 2 on a usage error (bad arguments, missing path,
unknown or duplicate model), 1 when generation fails (CasADi missing or not
the pinned version, a model file that does not load or is misnamed, an
output that cannot be written). Expected errors are one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import traceback
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

from . import CASADI_VERSION, __version__

if TYPE_CHECKING:
    from .model import Model

PROG = "kestrel-codegen"


class UsageError(Exception):
    """Bad command line: exit status 2."""


class GenerateError(Exception):
    """Generation failed: exit status 1."""


def find_models(paths: Sequence[Path]) -> dict[str, Path]:
    """Model name (file stem) -> resolved model file, in the order given."""
    found: dict[str, Path] = {}
    for given in paths:
        if given.is_dir():
            files = sorted(p for p in given.glob("*.py") if p.is_file() and not p.name.startswith("_"))
            if not files:
                raise UsageError(f"{given}: folder has no model files (*.py not starting with _)")
        elif given.is_file():
            if given.suffix != ".py":
                raise UsageError(f"{given}: not a model file (*.py)")
            files = [given]
        else:
            raise UsageError(f"{given}: no such file or folder")
        for path in (f.resolve() for f in files):
            other = found.setdefault(path.stem, path)
            if other != path:
                raise UsageError(f"model {path.stem!r} is defined twice: {other} and {path}")
    return found


def check_casadi() -> None:
    """Refuse any CasADi but the pinned one: generated code must be reproducible."""
    pip = f"python -m pip install casadi=={CASADI_VERSION}"
    try:
        import casadi
    except ImportError as exc:
        raise GenerateError(f"CasADi is not importable ({exc}); run `{pip}`") from exc
    found = getattr(casadi, "__version__", "of unknown version")
    if found != CASADI_VERSION:
        raise GenerateError(
            f"found CasADi {found}, {PROG} is pinned to {CASADI_VERSION} "
            f"(generated code must be reproducible); run `{pip}`"
        )


def _where(exc: BaseException, path: Path) -> str:
    """``path:line`` of the innermost frame of `exc` in the model file."""
    if isinstance(exc, SyntaxError) and exc.filename == str(path) and exc.lineno:
        return f"{path}:{exc.lineno}"
    lines = [f.lineno for f in traceback.extract_tb(exc.__traceback__) if f.filename == str(path)]
    return f"{path}:{lines[-1]}" if lines else str(path)


def load(path: Path) -> tuple[Model, list[Path]]:
    """Run a model file; its ``MODEL`` and ``SOURCES``."""
    from .model import Model

    spec = importlib.util.spec_from_file_location(f"kestrel_models.{path.stem}", path)
    assert spec is not None and spec.loader is not None  # a *.py file always has one
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        message = exc.msg if isinstance(exc, SyntaxError) else str(exc)
        raise GenerateError(f"{_where(exc, path)}: {type(exc).__name__}: {message}") from exc
    model = getattr(module, "MODEL", None)
    if not isinstance(model, Model):
        raise GenerateError(f"{path}: defines no MODEL (a kestrel_codegen.Model)")
    if model.name != path.stem:
        raise GenerateError(f"{path}: MODEL.name is {model.name!r}, the file must be named after it")
    sources = getattr(module, "SOURCES", [])
    if not isinstance(sources, (list, tuple)):
        raise GenerateError(f"{path}: SOURCES must be a list of paths, got {type(sources).__name__}")
    try:
        paths = [Path(s).resolve() for s in sources]
    except TypeError as exc:
        raise GenerateError(f"{path}: SOURCES must be a list of paths ({exc})") from exc
    for source in paths:
        if not source.is_file():
            raise GenerateError(f"{path}: SOURCES names {source}, which is not a file")
    return model, paths


def generate(args: argparse.Namespace) -> None:
    models = find_models(args.paths)
    if args.model:
        unknown = set(args.model) - set(models)
        if unknown:
            raise UsageError(f"unknown model(s) {sorted(unknown)}; have {sorted(models)}")
        models = {name: path for name, path in models.items() if name in args.model}
    check_casadi()
    from .emit import emit

    for name, path in models.items():
        model, sources = load(path)
        try:
            target = emit(model, args.out, sources, model_file=path)
        except (OSError, ValueError) as exc:
            raise GenerateError(f"{name}: {exc}") from exc
        print(f"kestrel codegen: wrote {target}", file=sys.stderr)


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog=PROG, description="Generate kestrel C kernels and manifests from model files."
    )
    top.add_argument(
        "--version", action="version", version=f"{PROG} {__version__} (CasADi {CASADI_VERSION} pinned)"
    )
    commands = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    gen = commands.add_parser(
        "generate",
        help="write OUT/<name>/{<name>.c, <name>.h, manifest.json} per model",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    gen.add_argument("paths", nargs="+", type=Path, metavar="PATH", help="model file or folder of model files")
    gen.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    gen.add_argument("--model", action="append", metavar="NAME", help="only this model (repeatable; default: all)")
    gen.set_defaults(run=generate)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command; the exit status (argparse exits with 2 by itself)."""
    args = parser().parse_args(argv)
    try:
        args.run(args)
    except UsageError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except GenerateError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 1
    return 0
