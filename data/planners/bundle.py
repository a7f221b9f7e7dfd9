"""Bundle a trained planner with a record of how it was made.

Run:  python data/planners/bundle.py out/ranker [--name ranker] [--recipe "make ranker"] [--out DIR]

Copies ``RUN/planner.pt`` (a ``warpick export`` TorchScript planner) to ``DIR/NAME.pt`` (default:
the folder of this script) and writes ``DIR/NAME.json`` beside it: the file's SHA-256 and size,
the recipe that made it, the git commit of the checkout that made it, the simulator's
and torch's versions, the planner's own metadata that a user checks it against (gripper, descent
rule, symmetries, weights' hash), every training shard in ``RUN`` (``*.mcap``: trials, successes,
outcomes by kind) and the training's last validation metrics (``RUN/train/csv/*/metrics.csv``).
``tests/test_bundled_planner.py`` checks the bundled file against this record and against the
closed loop's current defaults, so a change that the planner no longer fits is noticed.
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path


def _commit(folder: Path) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(folder), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def _shards(run: Path) -> list[dict]:
    from warpick.log import read_shard

    rows = []
    for path in sorted(run.glob("*.mcap")):
        shard = read_shard(path)
        kinds = Counter(t["kind"] for t in shard.trials)
        rows.append({"file": path.name, "piles": len(shard.piles), "trials": len(shard.trials),
                     "successes": kinds.get("success", 0), "kinds": dict(sorted(kinds.items())),
                     "complete": not shard.truncated})
    return rows


def _last_validation(run: Path) -> dict:
    """The last logged row of every ``val/`` metric in the training's CSV log, and its epoch."""
    logs = sorted((run / "train" / "csv").glob("*/metrics.csv"))
    if not logs:
        return {}
    last: dict = {}
    with open(logs[-1], newline="") as f:
        for row in csv.DictReader(f):
            for key, value in row.items():
                if key.startswith("val/") and value not in ("", None):
                    last[key] = float(value)
                    last["epoch"] = int(float(row["epoch"]))
    return last


def bundle(run: Path, out: Path, name: str, recipe: str) -> dict:
    import torch

    from warpick._runs import run_versions
    from warpick.cluster import file_sha256
    from warpick.planner import Planner

    source = run / "planner.pt"
    if not source.is_file():
        raise SystemExit(f"{source}: no planner there (run `{recipe}` first)")
    meta = Planner.load(source).metadata
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"{name}.pt"
    shutil.copyfile(source, target)
    shards = _shards(run)
    record = {
        "file": target.name, "sha256": file_sha256(target), "bytes": target.stat().st_size, "recipe": recipe,
        "commit": _commit(run),
        "versions": {**run_versions(), "torch": torch.__version__},
        "planner": {k: meta[k] for k in ("format", "version", "weights_sha256", "config_sha256", "gripper_sha256",
                                          "opening_m", "descent", "symmetries", "scoring", "image_hw_px",
                                          "pixel_size_m", "checkpoint")},
        "training": {"shards": shards, "trials": sum(s["trials"] for s in shards),
                     "successes": sum(s["successes"] for s in shards),
                     "kinds": dict(sorted(sum((Counter(s["kinds"]) for s in shards), Counter()).items())),
                     "last_validation": _last_validation(run)},
    }
    (out / f"{name}.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="the training folder: planner.pt, the shards, train/csv")
    parser.add_argument("--name", default="ranker")
    parser.add_argument("--recipe", default="make ranker")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    record = bundle(args.run, args.out, args.name, args.recipe)
    t = record["training"]
    print(f"{args.out / record['file']}: {record['bytes']} bytes, sha256 {record['sha256'][:12]}; "
          f"{t['trials']} training trials, {t['successes']} successes; last validation {t['last_validation']}")


if __name__ == "__main__":
    main()
