"""MCAP logs of piles and pick trials, written pile by pile as trials finish; the reader training uses.

One shard file per worker. Topics (JSON messages described by JSON schemas, zstd chunks):

- ``/pile/depth``: ``foxglove.RawImage``, encoding ``32FC1`` (float32 metres, NaN = no hit),
  one per pile; Foxglove shows it as an image.
- ``/pile/info``: ``warpick.PileInfo``: pile id, camera model and parameters, tray geometry,
  every part's name, mesh sha256, position [m] and quaternion ``[x, y, z, w]`` after settling:
  enough to re-render the depth image.
- ``/trial``: ``warpick.Trial``: pile id, grasp x, y [m] and u, v [px], yaw [rad], opening [m],
  descent depth [m], success, lifted_count, kind, proxy mode, timings.

A metadata record ``warpick`` holds the full config, the versions, the seeds and the schema
version.

Safety (what a crash, a kill or a second writer can do):

- A shard is written as ``NAME.partial`` and renamed to ``NAME`` when it is complete, so a file
  with the final name is always a whole run's; globs such as ``runs/*.mcap`` never pick up a
  run in progress or one that was stopped.
- The writer holds an exclusive lock on its ``.partial`` file: a second writer of the same shard
  is refused with a message, before it writes anything (the lock dies with its process, even
  under SIGKILL).
- :meth:`ShardWriter.write_pile` writes a pile's depth, info and trials together and closes the
  chunk after them, so a killed writer loses only the piles it had not written yet, and a cut or
  killed file reads, with the standard ``mcap`` reader too, up to its last whole chunk: whole
  piles. :func:`read_shard` says it was truncated.
"""

from __future__ import annotations

import base64
import glob
import json
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from .errors import WarpickError

SCHEMA_VERSION = 1
TOPIC_DEPTH = "/pile/depth"
TOPIC_INFO = "/pile/info"
TOPIC_TRIAL = "/trial"
CHUNK_SIZE = 64 * 1024

RAW_IMAGE_SCHEMA = {
    "title": "foxglove.RawImage",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "frame_id": {"type": "string"},
        "width": {"type": "integer"},
        "height": {"type": "integer"},
        "encoding": {"type": "string"},
        "step": {"type": "integer"},
        "data": {"type": "string", "contentEncoding": "base64"},
    },
}

PILE_INFO_SCHEMA = {
    "title": "warpick.PileInfo",
    "type": "object",
    "properties": {
        "schema_version": {"type": "integer"},
        "pile_id": {"type": "string"},
        "seed": {"type": "integer"},
        "camera": {"type": "object", "description": "kind (orthographic|pinhole), size [px], pixel size [m] or "
                   "intrinsics [px], pose (position [m], quaternion xyzw, OpenCV frame)"},
        "tray": {"type": "object", "description": "inner size, wall height and thickness, floor thickness [m]"},
        "proxy": {"type": "string"},
        "quaternion_order": {"const": "xyzw"},
        "parts": {"type": "array", "items": {"type": "object", "properties": {
            "name": {"type": "string"}, "mesh_sha256": {"type": "string"},
            "position_m": {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3},
            "quat_xyzw": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
            "present": {"type": "boolean", "description": "false: fell out of the bin while settling (parked)"}}}},
        "settle_s": {"type": "number"},
        "drop": {"type": "string", "description": "how the pile started: column or layers"},
        "spilled": {"type": "integer", "description": "parts that fell out of the bin while settling"},
        "stats": {"type": ["object", "null"], "description": "pile statistics (docs/formats.md): part_count, "
                  "resting_share, floor_coverage, height_m [m], visible_count, visible_share, top_part_resting"},
    },
    "required": ["schema_version", "pile_id", "camera", "tray", "parts"],
}

TRIAL_SCHEMA = {
    "title": "warpick.Trial",
    "type": "object",
    "properties": {
        "schema_version": {"type": "integer"},
        "pile_id": {"type": "string"},
        "trial_index": {"type": "integer"},
        "x_m": {"type": "number"}, "y_m": {"type": "number"},
        "u_px": {"type": "number"}, "v_px": {"type": "number"},
        "yaw_rad": {"type": "number"},
        "opening_m": {"type": "number"},
        "descent_depth_m": {"type": "number", "description": "how far below the surface at the grasp the tips went"},
        "z_target_m": {"type": "number"}, "z_stop_m": {"type": "number"},
        "grip_opening_m": {"type": "number"},
        "success": {"type": "boolean"},
        "lifted_count": {"type": "integer"},
        "kind": {"enum": ["success", "miss", "slip", "multi", "blocked", "palm", "unstable"]},
        "unstable_reason": {"enum": ["nan", "exploded", "thrown", "penetration"],
                            "description": "with kind unstable: why (the first that applies)"},
        "proxy": {"type": "string"},
        "grasp_source": {"type": "string", "description": "what aimed the grasp: sampled, or the run's policy"},
        "timings": {"type": "object", "description": "sim_s (simulated), wall_s [s]"},
    },
    "required": ["schema_version", "pile_id", "x_m", "y_m", "yaw_rad", "success", "kind"],
}


PARTIAL_SUFFIX = ".partial"


def partial_path(path: str | Path) -> Path:
    """Where a shard is written until it is complete: ``NAME.partial`` beside ``NAME``."""
    path = Path(path)
    return path.with_name(path.name + PARTIAL_SUFFIX)


def lock_file(path: Path, *, busy: str) -> int:
    """Open ``path`` (created if missing, with its folder; never truncated) and hold an exclusive
    lock on it.

    Returns the descriptor (closing it releases the lock; so does the process's death). A lock
    held elsewhere raises ``WarpickError(f"{path}: {busy}")``. A file renamed or removed by its
    holder between our open and our lock is opened again, so the lock is always on the file that
    has the name now. Without ``fcntl`` (Windows) nothing is locked.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        fcntl = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise WarpickError(f"{path}: cannot write ({exc.strerror or exc})") from None
    for _ in range(10):
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise WarpickError(f"{path}: cannot write ({exc.strerror or exc})") from None
        if fcntl is None:
            return fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise WarpickError(f"{path}: {busy}") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)
    raise WarpickError(f"{path}: cannot lock it (it keeps being replaced)")


class ShardWriter:
    """Writes one MCAP shard; use as a context manager so the file is always finished.

    Args:
        path: the ``.mcap`` file to create (its folder is created). It is written as
            ``path.partial`` (locked against a second writer) and renamed to ``path`` when
            closed complete (module docstring).
        metadata: the run's config, versions and seeds (stored as the ``warpick`` record).
    """

    def __init__(self, path: str | Path, *, metadata: dict):
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.partial_path = partial_path(self.path)
        fd = lock_file(self.partial_path, busy="another run is writing this shard now (the file is locked); "
                       "wait for it to finish or choose another --out")
        os.ftruncate(fd, 0)
        self._file = os.fdopen(fd, "wb")
        # Chunks are closed here, not by size inside the writer: a pile's records share one chunk.
        self._writer = Writer(self._file, chunk_size=1 << 40, compression=CompressionType.ZSTD)
        self._unflushed = 0
        self._writer.start(profile="", library="warpick")
        schema = lambda name, doc: self._writer.register_schema(name, "jsonschema", json.dumps(doc).encode())  # noqa: E731
        self._depth = self._writer.register_channel(TOPIC_DEPTH, "json", schema("foxglove.RawImage", RAW_IMAGE_SCHEMA))
        self._info = self._writer.register_channel(TOPIC_INFO, "json", schema("warpick.PileInfo", PILE_INFO_SCHEMA))
        self._trial = self._writer.register_channel(TOPIC_TRIAL, "json", schema("warpick.Trial", TRIAL_SCHEMA))
        self._writer.add_metadata("warpick", {"schema_version": str(SCHEMA_VERSION), **{
            k: v if isinstance(v, str) else json.dumps(v) for k, v in metadata.items()}})
        self._sequence = 0
        self._closed = False
        self.trial_count = 0

    def _add(self, channel: int, doc: dict, time_ns: int) -> None:
        self._sequence += 1
        data = json.dumps(doc).encode()
        self._writer.add_message(channel, time_ns, data, time_ns, self._sequence)
        self._unflushed += len(data)

    def write_pile(self, pile_id: str, depth_m: np.ndarray, info: dict, *, trials: Iterable[dict] = (),
                   time_ns: int) -> None:
        """Log a pile: its depth image (float32 metres [H, W]), its info (``warpick.PileInfo``) and
        its ``trials`` (``warpick.Trial``), together, then close the chunk (module docstring)."""
        if self._unflushed:
            self.flush()  # trials logged on their own so far keep a chunk of their own
        depth = np.ascontiguousarray(depth_m, dtype="<f4")
        image = {
            "timestamp": {"sec": time_ns // 1_000_000_000, "nsec": time_ns % 1_000_000_000},
            "frame_id": pile_id,
            "width": int(depth.shape[1]),
            "height": int(depth.shape[0]),
            "encoding": "32FC1",
            "step": int(depth.shape[1]) * 4,
            "data": base64.b64encode(depth.tobytes()).decode(),
        }
        self._add(self._depth, image, time_ns)
        self._write_info(pile_id, info, time_ns)
        for trial in trials:
            self._add_trial(trial, time_ns)
        self.flush()

    def write_pile_discarded(self, pile_id: str, info: dict, *, time_ns: int) -> None:
        """Log a pile that blew up: its info (with ``ok`` false and the ``reason``), no depth."""
        self._write_info(pile_id, info, time_ns)
        self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything written to the operating system."""
        self._writer.flush()
        self._file.flush()
        self._unflushed = 0

    def _write_info(self, pile_id: str, info: dict, time_ns: int) -> None:
        self._add(self._info, {"schema_version": SCHEMA_VERSION, "pile_id": pile_id, "quaternion_order": "xyzw", **info},
                  time_ns)

    def write_trial(self, trial: dict, *, time_ns: int) -> None:
        """Log one finished trial (``warpick.Trial``) on its own; its chunk closes at ``CHUNK_SIZE``
        bytes or at :meth:`flush`."""
        self._add_trial(trial, time_ns)
        if self._unflushed >= CHUNK_SIZE:
            self.flush()

    def _add_trial(self, trial: dict, time_ns: int) -> None:
        self._add(self._trial, {"schema_version": SCHEMA_VERSION, **trial}, time_ns)
        self.trial_count += 1

    def close(self, *, complete: bool = True) -> None:
        """Finish the file (summary, footer); ``complete``: rename it to its final name (else it
        stays ``.partial``: a run that was stopped or failed), then release the lock."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            if complete:
                os.replace(self.partial_path, self.path)
        finally:
            self._file.close()

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(complete=exc_type is None)


@dataclass
class Shard:
    """What one shard holds: metadata, piles (info and depth by pile id) and trials in order."""

    path: Path
    metadata: dict = field(default_factory=dict)
    piles: dict = field(default_factory=dict)
    """pile id -> {"info": dict, "depth": float32 [H, W]}."""
    trials: list = field(default_factory=list)
    truncated: bool = False

    @property
    def schema_version(self) -> int | None:
        value = self.metadata.get("schema_version")
        return int(value) if value is not None else None


def read_shard(path: str | Path) -> Shard:
    """Read a whole shard; a truncated file (crash, SIGKILL) is read up to its last whole chunk."""
    from mcap.records import Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    path = Path(path)
    shard = Shard(path)
    channels: dict[int, str] = {}
    depths: dict[str, np.ndarray] = {}
    finished = False
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == "warpick":
                    shard.metadata = dict(record.metadata)
                elif isinstance(record, Message):
                    _take_message(shard, depths, channels.get(record.channel_id), record.data)
                elif isinstance(record, Footer):
                    finished = True
    except FileNotFoundError:
        raise WarpickError(f"{path}: file not found") from None
    except WarpickError:
        raise
    except Exception as exc:  # a cut record raises mcap's EndOfFile, struct or zstd errors
        if not shard.metadata and not channels:
            raise WarpickError(f"{path}: not a warpick MCAP shard ({type(exc).__name__}: {exc})") from None
    shard.truncated = not finished
    if shard.schema_version is None:
        raise WarpickError(f"{path}: no warpick metadata record; not a warpick shard")
    if shard.schema_version != SCHEMA_VERSION:
        raise WarpickError(f"{path}: schema version {shard.schema_version}, this warpick reads {SCHEMA_VERSION}")
    for pile_id, depth in depths.items():
        shard.piles.setdefault(pile_id, {"info": None})["depth"] = depth
    return shard


def _take_message(shard: Shard, depths: dict, topic: str | None, data: bytes) -> None:
    doc = json.loads(data)
    if topic == TOPIC_DEPTH:
        if doc.get("encoding") != "32FC1":
            raise WarpickError(f"{shard.path}: depth encoding {doc.get('encoding')!r}, expected 32FC1")
        raw = base64.b64decode(doc["data"])
        depths[doc["frame_id"]] = np.frombuffer(raw, dtype="<f4").reshape(doc["height"], doc["width"]).copy()
    elif topic == TOPIC_INFO:
        shard.piles.setdefault(doc["pile_id"], {})["info"] = doc
    elif topic == TOPIC_TRIAL:
        shard.trials.append(doc)


def expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Paths and glob patterns -> sorted shard paths; an error when nothing matches."""
    out: list[Path] = []
    for p in paths:
        text = str(p)
        matches = sorted(glob.glob(text)) if any(c in text for c in "*?[") else [text]
        if not matches:
            raise WarpickError(f"{text}: no files match")
        out += [Path(m) for m in matches]
    if not out:
        raise WarpickError("no MCAP files given")
    return out


@dataclass
class TrialSample:
    """One trial with its pile's depth image (what training reads)."""

    trial: dict
    depth_m: np.ndarray
    pile: dict
    shard: Path


def read_shards(paths: Iterable[str | Path]) -> Iterator[Shard]:
    """Every shard of paths or globs; a truncated one is used up to its last chunk, with a warning."""
    for path in expand_paths(paths):
        shard = read_shard(path)
        if shard.truncated:
            warnings.warn(f"{path}: truncated (the writer did not finish); using its {len(shard.trials)} "
                          "complete trials", stacklevel=3)
        yield shard


def iter_trials(paths: Iterable[str | Path]) -> Iterator[TrialSample]:
    """Every trial of the shards (paths or globs) with its pile's depth and info.

    A truncated shard is used up to its last whole chunk, with a warning naming it.
    """
    for shard in read_shards(paths):
        path = shard.path
        for trial in shard.trials:
            pile = shard.piles.get(trial["pile_id"])
            if pile is None or "depth" not in pile or pile.get("info") is None:
                continue  # the pile's records were in the lost chunk
            yield TrialSample(trial, pile["depth"], pile["info"], path)


def mix_shards(box_shards, exact_shards, share: float, out: Path, seed: int) -> Path:
    """One shard holding, for each tray index, the box-simulated tray (a seeded ``share`` of the
    indices) or the exact-simulated one; both runs dropped the same trays."""
    box = [sh for sh in read_shards(box_shards)]
    exact = [sh for sh in read_shards(exact_shards)]
    ids = sorted({pid for sh in exact for pid in sh.piles})
    rng = np.random.default_rng(seed)
    boxed = set(rng.permutation(ids)[: int(round(share * len(ids)))].tolist())
    metadata = {k: v for k, v in exact[0].metadata.items() if k != "schema_version"}
    metadata["mixed"] = json.dumps({"box_share": share, "boxed_trays": len(boxed), "trays": len(ids)})
    with ShardWriter(out, metadata=metadata) as writer:
        for source, keep in ((box, lambda pid: pid in boxed), (exact, lambda pid: pid not in boxed)):
            for sh in source:
                for pid, pile in sh.piles.items():
                    if keep(pid) and pile.get("info") is not None and "depth" in pile:
                        writer.write_pile(pid, pile["depth"], pile["info"], time_ns=0)
                for t in sh.trials:
                    if keep(t["pile_id"]) and t["pile_id"] in sh.piles and "depth" in sh.piles[t["pile_id"]]:
                        writer.write_trial(t, time_ns=0)
    return out
