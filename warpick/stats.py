"""The statistics every report of warpick gives: intervals of shares, the ROC area, paired tests.

Each share is reported with a 95 % interval (Wilson's, or a bootstrap over trays where a tray's
attempts are not independent draws); two policies or models on the same piles are compared by
exact sign tests on the pairs whose outcomes differ.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import WarpickError


def wilson_interval(successes: int, trials: int, *, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a binomial share (95 % for ``z`` = 1.96); (0, 1) with no trials."""
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    centre = (p + z * z / (2 * trials)) / (1 + z * z / trials)
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / (1 + z * z / trials)
    return max(0.0, centre - half), min(1.0, centre + half)


def roc_auc(scores, labels) -> float:
    """Area under the ROC curve of ``scores`` for binary ``labels``: the share of (success, failure)
    pairs the scores order correctly, ties counted half (the Mann-Whitney statistic); NaN without
    both classes."""
    scores, labels = np.asarray(scores, dtype=float), np.asarray(labels).astype(bool)
    pos, neg = scores[labels], scores[~labels]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    greater = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    return float(greater / (len(pos) * len(neg)))


def sign_test_p(wins: int, losses: int, *, significant: int | None = None) -> float:
    """Exact two-sided sign test of paired outcomes: ``wins`` pairs where only the first succeeds
    against ``losses`` where only the second does, at p = 1/2 (1 when there are none); rounded to
    ``significant`` figures for a report (``None``: exact), so a small p never reads 0."""
    n = wins + losses
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(wins, losses) + 1)) / 2**n
    p = min(1.0, 2 * tail)
    return p if significant is None else float(f"{p:.{significant}g}")


def tray_bootstrap_interval(successes, trials, *, resamples: int = 10_000, seed: int = 0,
                            level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of ``sum(successes) / sum(trials)`` with the trays resampled
    (``successes[i]`` of ``trials[i]`` on tray i): a tray's attempts share its pile and are not
    independent draws, so this interval is the one to trust when they are clustered (the Wilson
    interval treats every attempt as independent). Resamples without a trial (possible where few
    trays have any: a rarely chosen part type) are left out. (0, 1) with no trials."""
    successes, trials = np.asarray(successes, dtype=float), np.asarray(trials, dtype=float)
    if successes.shape != trials.shape or successes.ndim != 1:
        raise WarpickError(f"successes and trials must be two lists of one length, got {successes.shape} and "
                           f"{trials.shape}")
    if trials.sum() <= 0:
        return 0.0, 1.0
    draw = np.random.default_rng(seed).integers(0, len(trials), size=(resamples, len(trials)))
    n = trials[draw].sum(axis=1)
    ratio = successes[draw].sum(axis=1)[n > 0] / n[n > 0]
    if ratio.size == 0:
        return 0.0, 1.0
    tail = (1 - level) / 2
    lo, hi = np.quantile(ratio, [tail, 1 - tail])
    return float(lo), float(hi)


def learned(table: dict) -> dict:
    """Did a model learn? Its accuracy on a test (``TP``, ``FP``, ``FN``, ``TN``) with a 95 % Wilson
    interval, against what a constant answer scores there: the larger class's share (0.5 on a
    balanced test), and the F of calling every trial a success. ``learned`` when the interval lies
    above the constant answer's accuracy; a model that answers one class never does."""
    positives, n = table["TP"] + table["FN"], table["TP"] + table["FP"] + table["FN"] + table["TN"]
    right = table["TP"] + table["TN"]
    low, high = wilson_interval(right, n)
    constant = max(positives, n - positives) / n if n else 0.5
    return {"test_accuracy": round(right / n, 3) if n else None, "test_accuracy_ci95": [round(low, 3), round(high, 3)],
            "constant_accuracy": round(constant, 3),
            "constant_F": round(2 * positives / (positives + n), 3) if n else None,
            "learned": bool(n and low > constant)}
