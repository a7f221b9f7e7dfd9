"""Reading the small YAML / JSON files users write (grippers, cameras), with errors that name the file."""

from __future__ import annotations

import json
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
