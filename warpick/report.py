"""``docs/results.md`` from the experiments' JSON files (:mod:`warpick.experiments`).

Every number in the report is read from ``OUT/NAME.json``; the pictures are copied beside it.
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import WarpickError
from .experiments import EXPERIMENTS, TRAIN_RANDOM_SHARE


def write_report(out: str | Path, path: str | Path = "docs/results.md") -> Path:
    """``docs/results.md`` from the experiments' JSON in ``out``; their pictures are copied beside it."""
    import shutil

    out, path = Path(out), Path(path)
    pictures = path.parent / "results"
    pictures.mkdir(parents=True, exist_ok=True)
    found = {name: json.loads((out / f"{name}.json").read_text()) for name in EXPERIMENTS if (out / f"{name}.json").exists()}
    if not found:
        raise WarpickError(f"no experiment results in {out}; run warpick experiment all first")
    for name in found:
        shutil.copyfile(out / f"{name}.png", pictures / f"{name}.png")
    lines = ["# Results", "",
             "Regenerate with `make results` (`warpick experiment all --report docs/results.md`); every number",
             "below comes from the JSON files that command writes to `out/experiments/`.", ""]
    any_doc = next(iter(found.values()))
    machine = any_doc["machine"]
    lines += [f"Machine: {machine['cores']} CPU cores ({machine['cpu']}), Python {machine['python']}, no GPU.", "",
              "Seeds (same seeds, same trials on the CPU): training piles 1, held-out piles 2, isolated parts 3,",
              "closed-loop trays 4, single-part training trays 5, their probe rounds 6 + 100 k (round k) and their",
              "tests 7, the boxes workload 10; network training `seed_everything` 0. Sizes of this run (`Sizes` in `warpick/experiments.py`): "
              + ", ".join(f"{k} {v}" for k, v in any_doc["sizes"].items()) + ".", ""]
    for name, doc in found.items():
        lines += _SECTIONS[name](doc) + ["", f"![{name}](results/{name}.png)", "",
                                         f"*`warpick experiment {name} --size {doc['size']}`: this run took "
                                         f"{doc['wall_s'] / 60:.1f} min wall, reusing whatever data sets and models "
                                         "an earlier run had made (their own times are in `out/experiments/work/`).*",
                                         ""]
    path.write_text("\n".join(lines))
    return path


def _boxes_section(doc: dict) -> list[str]:
    s = doc["sizes"]
    lines = ["## 1. Calculation time against the number of boxes (the paper's trade-off figure)", "",
             f"The same workload for every proxy: {s['boxes_piles']} piles of {s['part_count']} parts "
             f"({', '.join(doc['parts'])}), {s['boxes_trials']} trials each, one core, same seeds.", "",
             "| collision shapes | mean shapes / part | trials | success rate | pick wall s / trial | settle s / pile "
             "| successes failing with the exact shapes (95 % CI, n) |",
             "|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        share = r.get("exact_fail_share")
        exact = ("—" if share is None else
                 f"{share:.2f} ({r['exact_fail_ci95'][0]:.2f}–{r['exact_fail_ci95'][1]:.2f}, {r['replayed_successes']})")
        lines.append(f"| {r['label']} | {r['mean_shapes']} | {r['trials']} | {r['success_rate']:.3f} | "
                     f"{r['pick_s_per_trial']:.3f} | {r['settle_s_per_pile']:.2f} | {exact} |")
    if any("exact_fail_share" in r for r in doc["rows"]):
        lines += ["", "The last column: the first successes of each approximation run again on their own settled "
                  "piles with every part's exact shape (the reference geometry), from the same poses, depth image "
                  "and grasp (`warpick.replay.replay_trials`). A pile settled on the approximation does not rest on "
                  "the exact shapes, whose parts start up to the phantom gap above their supports and sag during the "
                  "trial: read the share as an upper bound on what the phantom volume costs."]
    return lines


def _table2_section(doc: dict) -> list[str]:
    o, p = doc["ours"], doc["paper"]
    sim = doc["simulation"]
    return ["## 2. Table II: the CNN on a balanced held-out set", "",
            f"CPU-small network, trained from scratch here in **{doc['train_wall_s'] / 60:.1f} min** "
            f"({doc['epochs']} epochs, {doc['train_trials']} balanced training trials x 4 symmetries, from "
            f"{sim['train']['trials']} simulated in {sim['train']['wall_s'] / 60:.1f} min: the paper's top-most-part "
            f"grasps and {TRAIN_RANDOM_SHARE:.0%} uniformly random ones); tested on {doc['test_trials']} trials "
            f"(successes and failures in equal numbers) of fresh piles simulated with another seed and the "
            f"paper's grasps only ({sim['test']['trials']} simulated). Goal: the paper's F 0.745 after at most "
            "an hour of training here.", "",
            "| | ours | paper |", "|---|---|---|",
            *[f"| {k} | {o[k]} | {p[k]} |" for k in ("TP", "FP", "FN", "TN", "precision", "recall", "F")],
            _learned_row(o)]


def _learned_row(table: dict) -> str:
    """Table II's accuracy row: its 95 % interval against a constant answer's accuracy, and the verdict."""
    from .stats import learned

    v = learned(table)
    low, high = v["test_accuracy_ci95"]
    said = "" if v["learned"] else " **not learned**: no result"
    return (f"| accuracy (95 %), against {v['constant_accuracy']:.2f} for a constant answer | "
            f"{v['test_accuracy'] or 0.0:.3f} ({low:.3f}–{high:.3f}){said} | — |")


def _approximation_section(doc: dict) -> list[str]:
    lines = ["## 3. Approximation analysis (Section VI-C (a))", "",
             "Isolated parts collided as boxes, the paper's grasps. Every successful pick is run again from the same",
             "pose with the part's exact shape (its fine convex decomposition): a *box-only* success fails there, an",
             "approximation error. A *phantom grip* stopped more than 2 mm wider than the exact part is along the",
             "closing line (the fingers met box volume the part lacks). The CNN is the Table II model. Paper: 15 of",
             "200 successes unrealistic, most of them scored low by the CNN.", "",
             "| part | successes | box-only | scored < 0.5 | mean p | mean p, the rest | phantom grips | scored < 0.5 | mean p |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in doc["parts"].items():
        b, g = r["box_only"], r["phantom_grip"]
        lines.append(f"| {name} | {r['successes']} | {b['count']} | {b['scored_below_0_5']} | {b['mean_p']} | "
                     f"{b['mean_p_others']} | {g['count']} | {g['scored_below_0_5']} | {g['mean_p']} |")
    return lines


def _closed_loop_section(doc: dict) -> list[str]:
    from .metrics import describe_comparison, describe_picked_by_type

    c = doc["config"]
    lines = ["## 4. Closed-loop picking in the reference-geometry simulation (beyond the paper)", "",
             f"{c['piles']} trays of {c['part_count']} parts simulated with the fine convex decomposition (not the",
             f"boxes); each policy picks until the tray is empty or {c['max_attempts']} attempts are spent.", "",
             "| policy | first-attempt success | successes / attempt (95 %: Wilson; trays resampled) | clearance | "
             "attempts | s / decision |",
             "|---|---|---|---|---|---|"]
    for name, m in doc["policies"].items():
        share = m.get("intervals", {}).get("successes_per_attempt", {})
        spread = ""
        if "ci95" in share:
            trays = share.get("ci95_trays")
            spread = f" ({share['ci95'][0]:.2f}–{share['ci95'][1]:.2f}"
            spread += f"; {trays[0]:.2f}–{trays[1]:.2f})" if trays else ")"
        lines.append(f"| {name} | {m['first_attempt_success']:.3f} | {m['successes_per_attempt']:.3f}{spread} | "
                     f"{m['clearance']:.3f} | {m['attempts']} | {m['decision_s_per_attempt']:.3f} |")
    if doc.get("paired"):
        lines += ["", "Paired by tray (the same trays resampled for both; exact sign tests):"]
        lines += [f"- {describe_comparison(pair, comparison)}." for pair, comparison in doc["paired"].items()]
    by_type = {name: m["picked_by_type"] for name, m in doc["policies"].items()
               if m.get("picked_by_type") and len(m["picked_by_type"]) > 1}
    if by_type:
        lines += ["", "Parts picked one at a time by type (picked / parts of that type in the trays): " + "; ".join(
            f"{name}: {describe_picked_by_type(counts)}" for name, counts in by_type.items()) + "."]
    lines += ["", "Outcomes per policy: " + "; ".join(
        f"{name}: " + ", ".join(f"{k} {v}" for k, v in m["outcomes"].items()) for name, m in doc["policies"].items()) + ".",
              "", "The CNN planners score 8 yaws x 24 x 24 positions; both CNNs are the CPU-small network:"]
    for name, model in doc.get("models", {}).items():
        t = model["table"]
        lines.append(f"- `{name}`: {model['train_trials']} balanced training trials, trained in "
                     f"{model['train_wall_s'] / 60:.1f} min; on its held-out set P {t['precision']}, R {t['recall']}, "
                     f"F {t['F']}.")
    lines += ["", "`random` picks a random candidate of the paper's 8 x 6 x 6 grid; `top_most` reads the simulator's",
              "part poses (privileged); `graspability` is Domae et al. (2014) on the depth image. The deterministic",
              "policies skip grasps that already failed on an unchanged tray."]
    return lines


def _tn_share(table: dict) -> str:
    """The test's failures a model scores below 0.5: TN / (TN + FP), with its 95 % Wilson interval."""
    from .stats import wilson_interval

    n = table["TN"] + table["FP"]
    if not n:
        return "—"
    lo, hi = wilson_interval(table["TN"], n)
    return f"{table['TN']}/{n} = {table['TN'] / n:.2f} ({lo:.2f}–{hi:.2f})"


def _rounds(doc: dict, part: dict) -> str:
    """How a part's share-study training data was grown, when it took more than one round."""
    rounds = part.get("train_rounds", 1)
    if rounds == 1:
        return ""
    sizes = doc.get("sizes", {})
    cap = sizes.get("single_max_per_class")
    return (f" ({rounds} rounds of {sizes.get('single_trays', '?')} trays, grown until the exact shapes held "
            f"{sizes.get('single_min_exact_successes', '?')} successes; each model trains on at most {cap} trials "
            "per class)")


def _share_section(doc: dict) -> list[str]:
    names = list(doc["parts"])
    lines = ["## 3 (b). Share of approximated objects in the training data (Section VI-C)", "",
             "One part on the tray. Training trays are simulated with the part collided as one box (a seeded share",
             "of them) or with its exact shape (the reference decomposition); every depth image shows the exact",
             "shape. The probes are grasps on fresh trays that succeed in the box simulation and fail when run",
             "again with the exact shape from the same pose; a correct model scores them below 0.5. Paper: correct",
             "while the approximated share is below about 30 %.", ""]
    if "probe_search" not in doc["parts"][names[0]]:  # a result written before the probe search
        return lines + ["*This result predates the probe search and its intervals; run the experiment again.*"]
    lines += ["Each probe is also run again with the exact shape three times with its grasp jittered (1 mm, 2°);",
              "a *consistent* probe fails every time, so its label does not turn on a millimetre. Per model (one",
              "per share): its accuracy on balanced fresh exact-shape trays, the failures of that test it scores",
              "below 0.5 (how well it calls an ordinary failure), then the probes it scores below 0.5, all and",
              "consistent ones, with 95 % Wilson intervals over the probes (for that one trained model).",
              "**not learned**: the accuracy's interval reaches 0.5, where a constant answer sits, so that",
              "model's scores say nothing.", ""]
    for n in names:
        d = doc["parts"][n]
        q = d["probe_search"]
        lo, hi = q["box_only_ci95"] or (0, 0)
        lines += [f"**{n}**: {q['trays']} fresh one-box trays, {q['trials']} trials, {q['box_successes']} box successes, "
                  f"of which {q['box_only']} fail with the exact shape ({q['box_only_share']:.2f}, {lo:.2f}–{hi:.2f}): the "
                  f"probes. Their jittered exact runs succeed {q['jittered_exact_success']:.2f} of the time; "
                  f"{q['consistent']} probes are consistent. Training data{_rounds(doc, d)}: {d['train_trials']['box']} box "
                  f"trials ({d['train_successes']['box']} successes) and {d['train_trials']['exact']} exact-shape trials "
                  f"({d['train_successes']['exact']} successes).", "",
                  "| boxed trays | test accuracy (95 %) | test failures < 0.5 | probes < 0.5 | consistent probes < 0.5 | "
                  "probes' mean p |",
                  "|---|---|---|---|---|---|"]
        for r in d["rows"]:
            alo, ahi = r["test_accuracy_ci95"]
            acc = f"{r['test_accuracy']:.2f} ({alo:.2f}–{ahi:.2f})" + ("" if r["learned"] else " **not learned**")
            cells = []
            for prefix in ("", "consistent_"):
                if not r[f"{prefix}probes"]:
                    cells.append("—")
                    continue
                clo, chi = r[f"{prefix}correct_ci95"]
                cells.append(f"{r[f'{prefix}correct']}/{r[f'{prefix}probes']} = {r[f'{prefix}correct_share']:.2f} "
                             f"({clo:.2f}–{chi:.2f})")
            lines.append(f"| {r['share_percent']} % | {acc} | {_tn_share(r['exact_test'])} | {cells[0]} | {cells[1]} | "
                         f"{r['mean_p']:.2f} |")
        lines.append("")
    return lines[:-1]


_SECTIONS = {"boxes": _boxes_section, "table2": _table2_section, "approximation": _approximation_section,
             "approximation-share": _share_section, "closed-loop": _closed_loop_section}
