"""The files users hand the commands and the files the commands write: small YAML / JSON files (grippers,
cameras), depth images, and outputs checked before long work and written whole; errors name the file."""

from __future__ import annotations

import json
import os
from pathlib import Path

from .errors import WarpickError


def read_mapping(path: str | Path, *, what: str) -> dict:
    """The one mapping a YAML (or, by its ``.json`` suffix, JSON) file holds; an empty file is ``{}``.

    Errors (missing, unreadable, bad syntax, not a mapping) are one line naming the file and
    ``what`` it was meant to be (e.g. "gripper file").
    """
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise WarpickError(f"{path}: cannot read the {what} ({getattr(exc, 'strerror', None) or exc})") from None
    is_json = path.suffix.lower() == ".json"
    try:
        if is_json:
            values = json.loads(text)
        else:
            import yaml

            values = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - a parse error of either format, named with the file
        raise WarpickError(f"{path}: not a valid {'JSON' if is_json else 'YAML'} {what} "
                           f"({str(exc).splitlines()[0]})") from None
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise WarpickError(f"{path}: a {what} holds one mapping of fields, got {type(values).__name__}")
    return values


def read_depth(path: Path):
    """A depth image as stored: .npy as saved (float metres), a 16-bit PNG as its integer units."""
    import numpy as np

    if not path.exists():
        raise WarpickError(f"{path}: file not found")
    try:
        if path.suffix.lower() == ".npy":
            depth = np.load(path)
        elif path.suffix.lower() == ".png":
            from PIL import Image

            raw = np.array(Image.open(path))
            if raw.dtype != np.uint16:
                raise WarpickError(f"{path}: a depth PNG must be 16-bit (got {raw.dtype})")
            depth = raw
        else:
            raise WarpickError(f"{path}: depth must be .npy (metres) or a 16-bit .png")
    except WarpickError:
        raise
    except Exception as exc:
        raise WarpickError(f"{path}: cannot read depth ({type(exc).__name__}: {exc})") from None
    if np.issubdtype(depth.dtype, np.integer):
        return depth
    return np.ascontiguousarray(depth, dtype=np.float32) if depth.dtype != np.float32 else depth


def check_writable(path: Path) -> None:
    """Fail before any long work when an output file cannot be written."""
    if path.is_dir():
        raise WarpickError(f"{path}: is a folder; give a file name")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WarpickError(f"{path}: cannot create its folder ({exc.strerror or exc})") from None
    if not os.access(path.parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise WarpickError(f"{path}: not writable")


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file and rename, so a failure never leaves half a file behind."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise WarpickError(f"{path}: cannot write ({exc.strerror or exc})") from None
