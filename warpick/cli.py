"""The ``warpick`` command: one subcommand per pipeline job.

Errors in the user's input print as one line ``warpick: error: ...`` (exit status 2); warnings
about repaired meshes print as ``warpick: warning: ...``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

from .errors import WarpickError


def _decompose(args: argparse.Namespace) -> int:
    from .approximation import Method, approximate
    from .mesh import load_part

    for out in (args.out, args.preview):
        if out is not None:
            _check_writable(out)
    # Load and validate every mesh first, so a bad file stops the run before any long work.
    parts = [load_part(p, units=args.units, scale=args.scale) for p in args.meshes]
    noun = "hulls" if args.method == Method.HULLS.value else "boxes"
    print(f"{'part':24s} {noun:>5s} {'coverage':>8s} {'excess':>7s} {'seconds':>8s}")
    results = []
    for part in parts:
        approx = approximate(
            part.mesh, max_boxes=args.max_boxes, method=args.method, seed=args.seed, cache=not args.no_cache
        )
        results.append((part, approx))
        cached = "  (cached)" if approx.from_cache else ""
        print(
            f"{part.name:24s} {approx.shape_count:5d} {approx.coverage:8.3f} {approx.excess:7.3f} "
            f"{approx.seconds:8.2f}{cached}",
            flush=True,
        )
    if args.out is not None:
        doc = {
            "format": "warpick.decomposition",
            "version": 1,
            "parts": [
                {"name": part.name, "source": str(part.source), **approx.to_dict()} for part, approx in results
            ],
        }
        _write_text_atomic(args.out, json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")
    if args.preview is not None:
        from .viz import save_preview

        try:
            save_preview(args.preview, [(part.name, part.mesh, approx) for part, approx in results])
        except OSError as exc:
            raise WarpickError(f"{args.preview}: cannot write ({exc.strerror or exc})") from None
        print(f"wrote {args.preview}")
    return 0


def _check_writable(path: Path) -> None:
    """Fail before any long work when an output file cannot be written."""
    if path.is_dir():
        raise WarpickError(f"{path}: is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WarpickError(f"{path}: cannot create its folder ({exc.strerror or exc})") from None
    if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise WarpickError(f"{path}: not writable")


def _write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a failure never leaves half a file behind."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise WarpickError(f"{path}: cannot write ({exc.strerror or exc})") from None


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="warpick", description="Learning-based bin-picking with Newton on Warp.")
    parser.add_argument("--version", action="version", version=f"warpick {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    dec = sub.add_parser(
        "decompose",
        help="approximate part meshes by oriented boxes (CoACD + one box per convex part)",
        description="Approximate each mesh by at most N oriented boxes (or convex hulls); print a table of "
        "part, boxes, coverage, excess and seconds; optionally write JSON and a preview picture.",
    )
    dec.add_argument("meshes", nargs="+", type=Path, metavar="MESH", help="mesh files (any format trimesh reads)")
    dec.add_argument("--max-boxes", type=_positive_int, default=10, metavar="N", help="most boxes per part (10)")
    dec.add_argument("--method", choices=["boxes", "hulls"], default="boxes", help="collision proxy (boxes)")
    dec.add_argument("--seed", type=int, default=0, help="CoACD and sampling seed (0)")
    dec.add_argument("--units", choices=["m", "cm", "mm", "in"], help="length unit of the files (default m)")
    dec.add_argument("--scale", type=float, help="metres per file unit; overrides --units")
    dec.add_argument("--out", type=Path, metavar="FILE.json", help="write the approximations as JSON")
    dec.add_argument("--preview", type=Path, metavar="FILE.png", help="draw mesh and boxes from a few views")
    dec.add_argument("--no-cache", action="store_true", help="recompute even when the cache has the result")
    dec.set_defaults(run=_decompose)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"warpick: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.showwarning = _show_warning
    try:
        return args.run(args)
    except WarpickError as exc:
        print(f"warpick: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("warpick: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
