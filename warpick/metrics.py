"""Closed-loop metrics: what :func:`warpick.evaluate.closed_loop` reports of each policy's trays.

Each share has its 95 % Wilson interval; successes per attempt and clearance also get an interval
that resamples whole trays (a tray's attempts share its pile), and two policies are compared paired
by tray (:func:`compare_policies`). The per-type breakdowns say which parts were picked and which
were aimed at; the per-attempt one how the picks fare as a tray is emptied; the per-score one
whether the policy's own score for its choices foretold their outcome. Functions take
:class:`~warpick.evaluate.TrayRun` lists (or their dicts, as stored).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict
from typing import TYPE_CHECKING, Sequence

import numpy as np

from .errors import WarpickError
from .stats import sign_test_p, tray_bootstrap_interval, wilson_interval

if TYPE_CHECKING:
    from .evaluate import TrayRun


HEADLINE = ("first_attempt_success", "successes_per_attempt", "clearance")
"""The metrics the bar charts show."""


def headline(metrics: dict) -> dict[str, dict[str, float]]:
    """Policy -> its :data:`HEADLINE` metrics, from :func:`closed_loop`'s ``metrics``."""
    return {name: {k: m[k] for k in HEADLINE} for name, m in metrics["policies"].items()}


def headline_intervals(metrics: dict) -> dict[str, dict[str, tuple[float, float]]]:
    """Policy -> the 95 % Wilson interval of each :data:`HEADLINE` metric."""
    return {name: {k: tuple(m["intervals"][k]["ci95"]) for k in HEADLINE} for name, m in metrics["policies"].items()}


def compare_policies(first: Sequence[TrayRun | dict], second: Sequence[TrayRun | dict], *, resamples: int = 10_000,
                     seed: int = 0, level: float = 0.95) -> dict:
    """``second`` against ``first`` on the same trays (each policy's :class:`TrayRun` list, or their
    dicts as in :func:`closed_loop`'s metrics), paired by tray.

    - ``difference``: second's successes per attempt less first's, with a paired percentile
      bootstrap interval (the same trays resampled for both, so the trays' common difficulty
      cancels and their clustering is counted);
    - ``picked``: on how many trays second picked more parts than first (``second_more``), fewer
      (``first_more``), and the exact sign test of those (``trays``: how many were compared);
    - ``first_attempt``: trays where only second's first attempt succeeded against only first's,
      with the sign test.
    """
    a = [r if isinstance(r, dict) else asdict(r) for r in first]
    b = [r if isinstance(r, dict) else asdict(r) for r in second]
    if len(a) != len(b) or any(x["pile_seed"] != y["pile_seed"] for x, y in zip(a, b)):
        raise WarpickError("the two policies did not run on the same trays (their tray counts or pile seeds differ)")
    if not a:
        raise WarpickError("no trays to compare")
    picked = np.array([[x["picked"], y["picked"]] for x, y in zip(a, b)], dtype=float)
    tries = np.array([[len(x["kinds"]), len(y["kinds"])] for x, y in zip(a, b)], dtype=float)
    rate = lambda p, t: np.divide(p, t, out=np.zeros_like(p), where=t > 0)  # noqa: E731
    difference = float(rate(picked[:, 1].sum(), tries[:, 1].sum()) - rate(picked[:, 0].sum(), tries[:, 0].sum()))
    draw = np.random.default_rng(seed).integers(0, len(a), size=(resamples, len(a)))
    sums_p, sums_t = picked[draw].sum(axis=1), tries[draw].sum(axis=1)
    diffs = rate(sums_p[:, 1], sums_t[:, 1]) - rate(sums_p[:, 0], sums_t[:, 0])
    tail = (1 - level) / 2
    lo, hi = np.quantile(diffs, [tail, 1 - tail])
    more, fewer = int((picked[:, 1] > picked[:, 0]).sum()), int((picked[:, 1] < picked[:, 0]).sum())
    first_ok = np.array([bool(x["kinds"]) and x["kinds"][0] == "success" for x in a])
    second_ok = np.array([bool(y["kinds"]) and y["kinds"][0] == "success" for y in b])
    only_b, only_a = int((second_ok & ~first_ok).sum()), int((first_ok & ~second_ok).sum())
    return {"trays": len(a),
            "difference": {"value": round(difference, 3), "ci95": [round(float(lo), 3), round(float(hi), 3)],
                           "method": "paired bootstrap over trays", "resamples": int(resamples)},
            "picked": {"second_more": more, "first_more": fewer,
                       "sign_test_p": sign_test_p(more, fewer, significant=3)},
            "first_attempt": {"only_second": only_b, "only_first": only_a,
                              "sign_test_p": sign_test_p(only_b, only_a, significant=3)}}


def describe_comparison(pair: str, comparison: dict) -> str:
    """One sentence of a :func:`compare_policies` result named ``pair`` (``"LATER vs EARLIER"``)."""
    d, k, f = comparison["difference"], comparison["picked"], comparison["first_attempt"]
    return (f"{pair}: successes / attempt {d['value']:+.3f} (95 % {d['ci95'][0]:+.3f} to {d['ci95'][1]:+.3f}, "
            f"paired over {comparison['trays']} trays); more parts picked on {k['second_more']} trays, fewer on "
            f"{k['first_more']} (sign test p = {k['sign_test_p']:.3g}); first attempt: only the first named "
            f"succeeded on {f['only_second']} trays, only the other on {f['only_first']} (p = {f['sign_test_p']:.3g})")


def paired_comparisons(metrics: dict) -> dict[str, dict]:
    """Every later policy against every earlier one of :func:`closed_loop`'s ``metrics`` (keys
    ``"LATER vs EARLIER"``), by :func:`compare_policies` on their trays."""
    names = list(metrics["policies"])
    return {f"{b} vs {a}": compare_policies(metrics["policies"][a]["trays"], metrics["policies"][b]["trays"])
            for i, a in enumerate(names) for b in names[i + 1:]}


def _share(successes: int, trials: int) -> dict:
    lo, hi = wilson_interval(successes, trials)
    return {"value": round(successes / trials, 3) if trials else 0.0, "ci95": [round(lo, 3), round(hi, 3)],
            "n": int(trials)}


def _rounded(interval: tuple[float, float]) -> list[float]:
    return [round(interval[0], 3), round(interval[1], 3)]


def picked_by_type(runs: Sequence[TrayRun], names: Sequence[str]) -> dict[str, dict] | None:
    """Part type -> parts of it picked one at a time and parts of it in the trays, with the share
    (the clearance of that type) and its interval resampling whole trays; None when a run lacks
    the counts (results stored before they were kept)."""
    if not runs or any(len(r.type_counts) != len(names) for r in runs):
        return None
    picked = np.array([np.bincount(r.picked_types, minlength=len(names)) for r in runs])
    counts = np.array([r.type_counts for r in runs])
    by_type = {}
    for k, name in enumerate(names):
        total = int(counts[:, k].sum())
        by_type[name] = {"picked": int(picked[:, k].sum()), "parts": total,
                         "clearance": round(float(picked[:, k].sum()) / total, 3) if total else 0.0,
                         "ci95_trays": _rounded(tray_bootstrap_interval(picked[:, k], counts[:, k]))}
    return by_type


def success_by_aimed_type(runs: Sequence[TrayRun], names: Sequence[str]) -> dict[str, dict] | None:
    """Part type aimed at (:attr:`TrayRun.aimed_types`; ``none``: the floor or the tray) ->
    attempts, successes and the success per attempt with its Wilson interval and one resampling
    whole trays; None when a run lacks the types (results stored before they were kept)."""
    if not runs or any(len(r.aimed_types) != len(r.kinds) for r in runs):
        return None
    labels = [*names, "none"]
    tried = np.zeros((len(runs), len(labels)), dtype=int)
    won = np.zeros_like(tried)
    for i, r in enumerate(runs):
        for aimed, kind in zip(r.aimed_types, r.kinds):
            tried[i, aimed] += 1  # -1, none, is the last column
            won[i, aimed] += kind == "success"
    by_type = {}
    for k, label in enumerate(labels):
        attempts, successes = int(tried[:, k].sum()), int(won[:, k].sum())
        if attempts or label != "none":
            by_type[label] = {"attempts": attempts, "successes": successes, **_share(successes, attempts),
                              "ci95_trays": _rounded(tray_bootstrap_interval(won[:, k], tried[:, k]))}
    return by_type


def success_by_attempt(runs: Sequence[TrayRun]) -> list[dict]:
    """Per attempt of a tray's run, first attempt first: the trays that made it (``attempts``), how
    many succeeded, and the share with its Wilson interval. A tray changes as it is picked: this says
    whether a policy's later picks, on bins being emptied, fare as its first."""
    longest = max((len(r.kinds) for r in runs), default=0)
    rows = []
    for k in range(longest):
        made = [r.kinds[k] == "success" for r in runs if len(r.kinds) > k]
        rows.append({"attempt": k + 1, "successes": int(sum(made)), **_share(int(sum(made)), len(made))})
    return rows


def success_by_score(runs: Sequence[TrayRun], *, bins: int = 4, resamples: int = 2000, seed: int = 0) -> dict | None:
    """Whether the policy's own score for its grasps (:attr:`TrayRun.scores`) foretold their outcome
    in the closed loop: the attempts split into ``bins`` of equal count by score, lowest first, each
    with its score range, mean score and success share (Wilson interval), and the ROC AUC of the
    scores for success with a 95 % interval resampling whole trays. On the policy's own choices
    (the best it saw on each tray), not on a fixed test set. None when a run lacks the scores
    (results stored before they were kept) or the policy scores nothing."""
    from .stats import roc_auc

    if not runs or any(len(r.scores) != len(r.kinds) for r in runs):
        return None
    scored = [(i, s, k == "success") for i, r in enumerate(runs) for s, k in zip(r.scores, r.kinds) if s is not None]
    if not scored:
        return None
    tray, score, ok = (np.array(column, dtype=kind) for column, kind in zip(zip(*scored), (int, float, bool)))
    order = np.argsort(score, kind="stable")
    rows = []
    for part in np.array_split(order, min(int(bins), len(order))):
        wins = int(ok[part].sum())
        rows.append({"score_range": [round(float(score[part].min()), 4), round(float(score[part].max()), 4)],
                     "mean_score": round(float(score[part].mean()), 4), "successes": wins, **_share(wins, len(part))})
    rng = np.random.default_rng(seed)
    members = [np.flatnonzero(tray == t) for t in np.unique(tray)]
    draws = []
    for _ in range(int(resamples)):
        pick = np.concatenate([members[t] for t in rng.integers(len(members), size=len(members))])
        draws.append(roc_auc(score[pick], ok[pick]))
    draws = np.asarray(draws)
    draws = draws[np.isfinite(draws)]
    auc = roc_auc(score, ok)
    return {"attempts": int(len(score)), "bins": rows,
            "auc": round(auc, 3) if np.isfinite(auc) else None,
            "auc_ci95_trays": _rounded(tuple(np.quantile(draws, [0.025, 0.975]))) if len(draws) else None}


def describe_success_by_score(by_score: dict) -> str:
    """A :func:`success_by_score` result as ``0.41-0.62: 30 / 50, ...; AUC 0.64 (0.55-0.72)``."""
    bins = ", ".join(f"{b['score_range'][0]:.3g}-{b['score_range'][1]:.3g}: {b['successes']} / {b['n']}"
                     for b in by_score["bins"])
    if by_score["auc"] is None:
        return bins + "; AUC undefined (one outcome only)"
    lo, hi = by_score["auc_ci95_trays"]
    return f"{bins}; AUC {by_score['auc']:.2f} ({lo:.2f}-{hi:.2f})"


def describe_success_by_attempt(rows: list[dict]) -> str:
    """A :func:`success_by_attempt` result as ``1: 9 / 10, 2: 7 / 10, ...`` (printed by ``warpick evaluate``)."""
    return ", ".join(f"{r['attempt']}: {r['successes']} / {r['n']}" for r in rows)


def describe_success_by_aimed_type(by_type: dict[str, dict]) -> str:
    """Successes per attempt of each type aimed at, as in ``gear 3 / 20 = 0.15 (0.05-0.36)`` (a
    :func:`success_by_aimed_type` result; printed by ``warpick evaluate``)."""
    return ", ".join(f"{name} {c['successes']} / {c['attempts']}"
                     + (f" = {c['value']:.2f} ({c['ci95'][0]:.2f}-{c['ci95'][1]:.2f})" if c["attempts"] else "")
                     for name, c in by_type.items())


def describe_picked_by_type(by_type: dict[str, dict]) -> str:
    """The parts of each type picked against the parts of that type, as in ``gear 3 / 7, bolt 1 / 3``
    (a :func:`picked_by_type` result; printed by ``warpick evaluate`` and written in the report)."""
    return ", ".join(f"{name} {c['picked']} / {c['parts']}" for name, c in by_type.items())


def tray_metrics(runs: Sequence[TrayRun], names: Sequence[str]) -> dict:
    """One policy's metrics over its trays' runs (``names``: the part types, in order): counts, the
    shares with their intervals, outcomes and failures by kind, how the runs ended, the unstable
    trials' reasons and the per-type breakdowns (module docstring)."""
    attempts = sum(len(r.kinds) for r in runs)
    successes = sum(r.picked for r in runs)
    first = [r.kinds[0] == "success" for r in runs if r.kinds]
    parts = sum(r.parts for r in runs)
    kinds: dict[str, int] = {}
    for r in runs:
        for k in r.kinds:
            kinds[k] = kinds.get(k, 0) + 1
    ended: dict[str, int] = {}
    for r in runs:
        key = r.ended if r.ended in ("empty", "failures", "budget") else "pile failed"
        ended[key] = ended.get(key, 0) + 1
    return {
        "trays": len(runs),
        "attempts": attempts,
        "successes": successes,
        "first_attempt_success": round(float(np.mean(first)), 3) if first else 0.0,
        "successes_per_attempt": round(successes / attempts, 3) if attempts else 0.0,
        "clearance": round(successes / parts, 3) if parts else 0.0,
        "intervals": {"successes_per_attempt": {**_share(successes, attempts), "ci95_trays": _rounded(
                          tray_bootstrap_interval([r.picked for r in runs], [len(r.kinds) for r in runs]))},
                      "first_attempt_success": _share(int(sum(first)), len(first)),
                      "clearance": {**_share(successes, parts), "ci95_trays": _rounded(
                          tray_bootstrap_interval([r.picked for r in runs], [r.parts for r in runs]))}},
        "emptied_trays": sum(r.ended == "empty" for r in runs),
        "settle_retries": sum(r.settle_retries for r in runs),
        "ended": dict(sorted(ended.items())),
        "outcomes": dict(sorted(kinds.items())),
        "failures": {k: v for k, v in sorted(kinds.items()) if k != "success"},
        "unstable_reasons": dict(Counter(u for r in runs for u in r.unstable_reasons).most_common()),
        "picked_by_type": picked_by_type(runs, names),
        "success_by_aimed_type": success_by_aimed_type(runs, names),
        "success_by_attempt": success_by_attempt(runs),
        "success_by_score": success_by_score(runs),
    }
