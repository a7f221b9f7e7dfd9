"""MCAP shards: round trip, truncated files, signals, bad input."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import numpy as np
import pytest

from warpick import WarpickError
from warpick.log import SCHEMA_VERSION, ShardWriter, iter_trials, partial_path, read_shard


def _write(path, piles=3, trials=40, size=64):
    rng = np.random.default_rng(0)
    depths, records = {}, []
    with ShardWriter(path, metadata={"config": {"seed": 1}, "note": "test"}) as writer:
        for p in range(piles):
            pile_id = f"pile{p}"
            depth = rng.uniform(0.4, 0.5, (size, size)).astype(np.float32)
            depth[0, 0] = np.nan
            depths[pile_id] = depth
            pile = [{"pile_id": pile_id, "trial_index": k, "x_m": float(rng.normal()), "y_m": 0.0,
                     "yaw_rad": 1.0, "success": bool(k % 2), "kind": "success" if k % 2 else "miss"}
                    for k in range(trials)]
            writer.write_pile(pile_id, depth, {"camera": {"kind": "orthographic"}, "tray": {}, "parts": []},
                              trials=pile, time_ns=p)
            records += pile
    return depths, records


def test_round_trip(tmp_path):
    path = tmp_path / "run.mcap"
    depths, records = _write(path)
    shard = read_shard(path)
    assert not shard.truncated and shard.schema_version == SCHEMA_VERSION
    assert json.loads(shard.metadata["config"]) == {"seed": 1} and shard.metadata["note"] == "test"
    assert [{k: t[k] for k in r} for t, r in zip(shard.trials, records)] == records and len(shard.trials) == len(records)
    for pile_id, depth in depths.items():
        np.testing.assert_array_equal(shard.piles[pile_id]["depth"], depth)
        assert shard.piles[pile_id]["info"]["quaternion_order"] == "xyzw"
    samples = list(iter_trials([str(tmp_path / "*.mcap")]))
    assert len(samples) == len(records)
    np.testing.assert_array_equal(samples[-1].depth_m, depths["pile2"])


def test_foxglove_image_message(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "run.mcap"
    _write(path, piles=1, trials=1, size=8)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        topics = {c.topic for c in summary.channels.values()}
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        image = next(json.loads(m.data) for _, c, m in reader.iter_messages(topics=["/pile/depth"]))
    assert schemas["foxglove.RawImage"] == "jsonschema" and {"/pile/depth", "/pile/info", "/trial"} <= topics
    assert image["encoding"] == "32FC1" and image["step"] == 8 * 4 and image["width"] == 8


def test_a_cut_copy_keeps_whole_piles_for_our_reader_and_the_standard_one(tmp_path):
    from mcap.reader import NonSeekingReader

    path = tmp_path / "run.mcap"
    _, records = _write(path, piles=4, trials=400)
    data = path.read_bytes()
    counts = []
    for fraction in (0.3, 0.6, 0.9):
        cut = tmp_path / f"cut{fraction}.mcap"
        cut.write_bytes(data[: int(len(data) * fraction)])
        shard = read_shard(cut)
        assert shard.truncated
        assert shard.trials == [t for t in read_shard(path).trials[: len(shard.trials)]]
        for pile_id, pile in shard.piles.items():  # every pile it has, whole: depth, info, all 400 trials
            assert "depth" in pile and pile["info"] is not None
            assert sum(t["pile_id"] == pile_id for t in shard.trials) == 400
        counts.append(len(shard.trials))
        with pytest.warns(UserWarning, match="truncated"):
            list(iter_trials([cut]))
        standard = []
        with open(cut, "rb") as f:
            try:
                for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                    standard.append(channel.topic)
            except Exception:  # the cut chunk: everything before it was read
                pass
        assert standard.count("/trial") == len(shard.trials) and standard.count("/pile/depth") == len(shard.piles)
    assert 0 < counts[0] < counts[1] < counts[2] < len(records)


def test_bad_shards(tmp_path):
    with pytest.raises(WarpickError, match="nothing.mcap: file not found"):
        read_shard(tmp_path / "nothing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"definitely not mcap")
    with pytest.raises(WarpickError, match="junk.mcap: not a warpick MCAP shard"):
        read_shard(junk)
    with pytest.raises(WarpickError, match="no files match"):
        list(iter_trials([str(tmp_path / "none-*.mcap")]))
    import warpick.log as log

    old = tmp_path / "old.mcap"
    _write(old, piles=1, trials=1)
    log_version = log.SCHEMA_VERSION
    try:
        log.SCHEMA_VERSION = log_version + 1
        with pytest.raises(WarpickError, match=f"old.mcap: schema version {log_version}, this warpick reads"):
            read_shard(old)
    finally:
        log.SCHEMA_VERSION = log_version


WRITER_SCRIPT = """
import signal, sys, time, numpy as np
# As in a terminal: a shell that starts this in the background may have set SIGINT to be ignored.
signal.signal(signal.SIGINT, signal.default_int_handler)
from warpick.log import ShardWriter
from warpick._runs import stop_on_signals
with stop_on_signals(), ShardWriter(sys.argv[1], metadata={}) as w:
    w.write_pile("p", np.zeros((4, 4), np.float32), {"camera": {}, "tray": {}, "parts": []}, time_ns=0)
    try:
        for k in range(10**9):
            w.write_trial({"pile_id": "p", "x_m": 0.0, "y_m": 0.0, "yaw_rad": 0.0, "success": True,
                           "kind": "success", "pad": "x" * 200}, time_ns=k)
            if k == 2000:
                print("ready", flush=True)
            time.sleep(0.0001)
    except KeyboardInterrupt:
        pass
"""


@pytest.mark.parametrize(("sig", "finished"), [(signal.SIGTERM, True), (signal.SIGINT, True), (signal.SIGKILL, False)])
def test_signals(tmp_path, sig, finished):
    path = tmp_path / "live.mcap"
    proc = subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    proc.send_signal(sig)
    proc.wait(timeout=30)
    assert path.exists() is finished  # a killed writer's file keeps its .partial name
    shard = read_shard(path if finished else partial_path(path))
    assert shard.truncated is (not finished)
    assert len(shard.trials) >= 1000 and "p" in shard.piles


def test_mix_shards_takes_each_tray_from_one_run(tmp_path):
    """A seeded share of the trays from the box run, the rest from the exact run, trials with their tray."""
    from warpick.log import ShardWriter, mix_shards, read_shard

    runs = {}
    for name in ("box", "exact"):
        path = tmp_path / f"{name}.mcap"
        with ShardWriter(path, metadata={"run": name}) as writer:
            for k in range(10):
                writer.write_pile(f"p{k}", np.full((4, 4), 0.5 if name == "box" else 0.4, np.float32),
                                  {"pile_id": f"p{k}", "source": name}, time_ns=k)
                writer.write_trial({"pile_id": f"p{k}", "trial_index": 0, "source": name, "success": name == "box"},
                                   time_ns=k)
        runs[name] = [path]
    mixed = read_shard(mix_shards(runs["box"], runs["exact"], 0.3, tmp_path / "mixed.mcap", seed=0))
    sources = {pid: pile["info"]["source"] for pid, pile in mixed.piles.items()}
    assert len(sources) == 10 and sum(s == "box" for s in sources.values()) == 3
    assert all(t["source"] == sources[t["pile_id"]] for t in mixed.trials) and len(mixed.trials) == 10
    assert all(pile["depth"][0, 0] == np.float32(0.5 if sources[pid] == "box" else 0.4) for pid, pile in mixed.piles.items())
    again = read_shard(mix_shards(runs["box"], runs["exact"], 0.3, tmp_path / "again.mcap", seed=0))
    assert {pid: p["info"]["source"] for pid, p in again.piles.items()} == sources
