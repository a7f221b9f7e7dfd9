"""Generation on Ray: the same trials as one machine, retries never double-count, resume, refusals."""

from __future__ import annotations

import json
import os

import pytest

import warpick
from warpick import WarpickError
from warpick.log import read_shard
from warpick.simulate import SimulateConfig, simulate

ray = pytest.importorskip("ray", reason="Ray is the optional extra warpick[ray]")
from warpick.cluster import shard_ranges, simulate_on_ray  # noqa: E402

CONFIG = SimulateConfig(piles=4, trials_per_pile=2, part_count=3, seed=11, worlds=4)


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="ERROR",
             runtime_env={"env_vars": {"WARP_CACHE_PATH": os.environ["WARP_CACHE_PATH"]}})
    yield
    ray.shutdown()


def _parts():
    found = {p.name: p for p in warpick.bundled_parts()}
    return [found["hex_prism"], found["l_bracket"]]


def _records(paths):
    out = {}
    for path in paths:
        for t in read_shard(path).trials:
            out[(t["pile_id"], t["trial_index"])] = {k: v for k, v in t.items() if k != "timings"}
    return out


def test_shard_ranges_cover_every_pile_once():
    assert shard_ranges(10, 3) == [(0, 3), (3, 7), (7, 10)]
    assert shard_ranges(2, 5) == [(0, 1), (1, 2)]


def test_ray_run_retries_resumes_and_matches_one_machine(cluster, tmp_path):
    parts = _parts()
    out = tmp_path / "ray"
    manifest, report = simulate_on_ray(parts, out, CONFIG, shards=2, progress=False, fail_once=[1])
    assert sorted(manifest.shards) == ["0", "1"] and manifest.trials == report.trials == 8
    assert (out / "shard-00001.mcap.failed-once").exists()  # shard 1 failed once and was retried
    assert not list(out.glob("*.partial"))
    doc = json.loads((out / "manifest.json").read_text())
    assert doc["trials"] == 8 and [s["piles"] for s in doc["shards"].values()] == [[0, 2], [2, 4]]
    shards = sorted(out.glob("shard-*.mcap"))
    ray_records = _records(shards)
    assert len(ray_records) == 8  # each trial once: the failed try left nothing that counts

    simulate(parts, tmp_path / "local.mcap", CONFIG, progress=False)
    assert _records([tmp_path / "local.mcap"]) == ray_records  # same seeds, same trials

    before = {p.name: p.stat().st_mtime_ns for p in shards}
    (out / "shard-00000.mcap").unlink()
    manifest, _ = simulate_on_ray(parts, out, CONFIG, shards=2, progress=False)
    assert manifest.trials == 8 and (out / "shard-00000.mcap").exists()
    assert (out / "shard-00001.mcap").stat().st_mtime_ns == before["shard-00001.mcap"]  # finished: skipped

    with pytest.raises(WarpickError, match="the manifest of another run"):
        simulate_on_ray(parts, out, SimulateConfig(piles=4, trials_per_pile=3, part_count=3, seed=11), shards=2,
                        progress=False)


def test_simulate_command_with_ray(cluster, tmp_path, capsys):
    from warpick.cli import main

    args = ["simulate", "--parts", *[str(p.source) for p in _parts()], "--part-count", "2", "--piles", "2",
            "--trials-per-pile", "1", "--seed", "4", "--shards", "2", "--quiet", "--ray"]
    assert main([*args, "--out", str(tmp_path / "run.mcap")]) == 2
    assert "with --ray, --out is a folder" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "run")]) == 0
    assert "2 shards, 2 trials" in capsys.readouterr().out
    assert len(list((tmp_path / "run").glob("shard-*.mcap"))) == 2
