"""The statistics the evaluations report, against their definitions and brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from warpick import WarpickError
from warpick.metrics import compare_policies
from warpick.stats import roc_auc, sign_test_p, tray_bootstrap_interval, wilson_interval


@pytest.mark.parametrize("successes, trials", [(0, 10), (3, 10), (10, 10), (57, 70), (450, 500)])
def test_wilson_interval_matches_its_definition(successes, trials):
    """The interval is every p whose score test accepts the observed share: |p_hat - p| <= z sqrt(p(1-p)/n)."""
    p = np.linspace(0.0, 1.0, 200_001)
    accepted = p[np.abs(successes / trials - p) <= 1.96 * np.sqrt(p * (1 - p) / trials)]
    lo, hi = wilson_interval(successes, trials)
    assert lo == pytest.approx(accepted.min(), abs=2e-5) and hi == pytest.approx(accepted.max(), abs=2e-5)



def test_roc_auc_is_torchmetrics_auroc_and_counts_ties_half():
    from torchmetrics.functional.classification import binary_auroc

    rng = np.random.default_rng(3)
    labels = rng.random(300) < 0.4
    scores = np.round(rng.random(300) * 0.5 + 0.3 * labels, 2)  # rounded: many ties
    reference = float(binary_auroc(torch.tensor(scores), torch.tensor(labels.astype(int)), thresholds=None))
    assert roc_auc(scores, labels) == pytest.approx(reference, abs=1e-6)
    assert roc_auc([0.5, 0.5], [1, 0]) == 0.5 and roc_auc([0.9, 0.1], [1, 0]) == 1.0
    assert math.isnan(roc_auc([0.3, 0.4], [1, 1]))


@pytest.mark.parametrize("wins, losses", [(0, 0), (3, 0), (7, 5), (28, 12), (2, 9)])
def test_sign_test_p_is_the_share_of_sign_patterns_at_least_as_lopsided(wins, losses):
    """Every one of the 2^n patterns of n fair coin flips, counted when its smaller side is <= the observed one."""
    import itertools

    n = wins + losses
    if n > 16:  # enumerate the counts instead of the patterns
        extreme = sum(math.comb(n, k) for k in range(n + 1) if min(k, n - k) <= min(wins, losses)) / 2**n
    else:
        extreme = np.mean([min(sum(f), n - sum(f)) <= min(wins, losses) for f in itertools.product((0, 1), repeat=n)]) if n else 1.0
    assert sign_test_p(wins, losses) == pytest.approx(min(1.0, extreme), abs=1e-12)
    reported = sign_test_p(wins, losses, significant=3)
    assert reported == pytest.approx(min(1.0, extreme), rel=5e-3) and reported == float(f"{reported:.3g}")


def test_tray_bootstrap_with_one_attempt_per_tray_is_the_binomial_interval():
    """Independent attempts (one per tray): the bootstrap's interval is the normal one, p +- 1.96 sqrt(p(1-p)/n)."""
    successes = (np.arange(400) % 20 < 9).astype(int)  # 180 of 400
    lo, hi = tray_bootstrap_interval(successes, np.ones(400, int), resamples=20_000)
    half = 1.96 * math.sqrt(0.45 * 0.55 / 400)
    assert lo == pytest.approx(0.45 - half, abs=0.006) and hi == pytest.approx(0.45 + half, abs=0.006)


def test_tray_bootstrap_counts_trays_whose_attempts_all_go_one_way_once():
    """100 trays of 4 attempts that all succeed or all fail carry the information of 100 attempts, not 400:
    the interval is the one-attempt-per-tray interval over 100, twice the width of Wilson's over 400."""
    tray_ok = np.arange(100) % 20 < 9
    lo, hi = tray_bootstrap_interval(4 * tray_ok, np.full(100, 4), resamples=20_000)
    one = tray_bootstrap_interval(tray_ok.astype(int), np.ones(100, int), resamples=20_000)
    assert (lo, hi) == pytest.approx(one, abs=1e-9)
    w_lo, w_hi = wilson_interval(180, 400)
    assert (hi - lo) / (w_hi - w_lo) == pytest.approx(2.0, rel=0.12)
    assert tray_bootstrap_interval([], []) == (0.0, 1.0)
    with pytest.raises(WarpickError, match="one length"):
        tray_bootstrap_interval([1, 2], [3])


def _trays(picked, attempts, seeds=None, first=None):
    seeds = range(len(picked)) if seeds is None else seeds
    first = [p > 0 for p in picked] if first is None else first
    return [{"pile_seed": s, "picked": int(p), "parts": 10,
             "kinds": (["success"] if f else ["miss"]) + ["miss"] * (int(a) - 1)} for s, p, a, f in
            zip(seeds, picked, attempts, first)]


def test_comparing_a_policy_with_itself_finds_no_difference_and_a_uniform_gain_is_signed():
    rng = np.random.default_rng(1)
    attempts = rng.integers(3, 10, size=30)
    picked = rng.integers(0, 3, size=30)
    same = compare_policies(_trays(picked, attempts), _trays(picked, attempts))
    assert same["difference"]["value"] == 0 and same["difference"]["ci95"] == [0, 0]
    assert same["picked"]["sign_test_p"] == 1.0 and same["first_attempt"]["sign_test_p"] == 1.0
    better = compare_policies(_trays(picked, attempts), _trays(picked + 1, attempts))
    assert better["difference"]["value"] == pytest.approx(30 / attempts.sum(), abs=1e-3)
    assert better["picked"] == {"second_more": 30, "first_more": 0, "sign_test_p": float(f"{2 * 0.5**30:.3g}")}
    assert better["picked"]["sign_test_p"] > 0  # a small p is not rounded to zero
    assert better["difference"]["ci95"][0] > 0
    assert compare_policies(_trays(picked + 1, attempts), _trays(picked, attempts))["difference"]["ci95"][1] < 0


def test_pairing_by_tray_removes_the_trays_common_difficulty():
    """Trays whose difficulty both policies share: the paired interval of the difference is narrower
    than one from the two policies' own tray-bootstrap intervals taken as independent."""
    rng = np.random.default_rng(2)
    easy = rng.random(50) < 0.5
    attempts = np.full(50, 8)
    a = np.where(easy, 6, 1)
    b = a + rng.integers(0, 2, size=50)
    paired = compare_policies(_trays(a, attempts), _trays(b, attempts))["difference"]
    (a_lo, a_hi), (b_lo, b_hi) = (tray_bootstrap_interval(x, attempts) for x in (a, b))
    independent_half = 1.0 * math.hypot((a_hi - a_lo) / 2, (b_hi - b_lo) / 2)
    assert (paired["ci95"][1] - paired["ci95"][0]) / 2 < 0.5 * independent_half


def test_first_attempts_are_compared_tray_by_tray_and_other_trays_are_refused():
    first_a, first_b = [True, True, False, False, False], [True, False, True, True, True]
    c = compare_policies(_trays([1] * 5, [3] * 5, first=first_a), _trays([1] * 5, [3] * 5, first=first_b))
    assert c["first_attempt"] == {"only_second": 3, "only_first": 1, "sign_test_p": sign_test_p(3, 1, significant=3)}
    with pytest.raises(WarpickError, match="same trays"):
        compare_policies(_trays([1, 1], [2, 2]), _trays([1, 1], [2, 2], seeds=[0, 7]))
    with pytest.raises(WarpickError, match="same trays"):
        compare_policies(_trays([1, 1], [2, 2]), _trays([1], [2]))


def test_parts_picked_by_type_are_counted_against_the_parts_of_that_type():
    from warpick.evaluate import TrayRun
    from warpick.metrics import picked_by_type

    runs = [TrayRun(0, 5, kinds=["success"] * 3, picked=3, type_counts=[3, 2], picked_types=[0, 0, 1]),
            TrayRun(1, 5, kinds=["success", "miss"], picked=1, type_counts=[4, 1], picked_types=[0])]
    by = picked_by_type(runs, ["gear", "bolt"])
    assert {k: (v["picked"], v["parts"]) for k, v in by.items()} == {"gear": (3, 7), "bolt": (1, 3)}
    assert by["gear"]["clearance"] == round(3 / 7, 3)
    lo, hi = by["bolt"]["ci95_trays"]
    assert lo <= 1 / 3 <= hi
    # Results stored before the counts were kept: no breakdown, rather than a wrong one.
    assert picked_by_type(runs + [TrayRun(2, 5, kinds=["miss"])], ["gear", "bolt"]) is None


def test_success_by_aimed_type_counts_each_attempt_under_the_type_it_aimed_at():
    from warpick.evaluate import TrayRun
    from warpick.metrics import describe_success_by_aimed_type, success_by_aimed_type

    runs = [TrayRun(0, 5, kinds=["success", "miss", "success"], picked=2, aimed_types=[0, 1, -1]),
            TrayRun(1, 5, kinds=["blocked", "success"], picked=1, aimed_types=[0, 0])]
    by = success_by_aimed_type(runs, ["gear", "bolt"])
    assert {k: (v["successes"], v["attempts"]) for k, v in by.items()} == {"gear": (2, 3), "bolt": (0, 1),
                                                                          "none": (1, 1)}
    assert by["gear"]["ci95"] == [round(x, 3) for x in wilson_interval(2, 3)]
    assert sum(v["attempts"] for v in by.values()) == 5
    assert describe_success_by_aimed_type(by).startswith("gear 2 / 3 = 0.67 (")
    # No attempt over the floor: no "none" entry; a type never aimed at is listed with 0 attempts.
    plain = success_by_aimed_type([TrayRun(0, 5, kinds=["miss"], aimed_types=[1])], ["gear", "bolt"])
    assert list(plain) == ["gear", "bolt"] and plain["gear"]["attempts"] == 0
    assert "gear 0 / 0," in describe_success_by_aimed_type(plain)
    # Results stored before the aimed types were kept: no breakdown, rather than a wrong one.
    assert success_by_aimed_type(runs + [TrayRun(2, 5, kinds=["miss"])], ["gear", "bolt"]) is None


def test_success_by_attempt_counts_the_trays_that_reached_each_attempt():
    from warpick.evaluate import TrayRun
    from warpick.metrics import describe_success_by_attempt, success_by_attempt, tray_metrics

    runs = [TrayRun(0, 5, kinds=["success", "miss", "success"], picked=2),
            TrayRun(1, 5, kinds=["blocked", "success"], picked=1),
            TrayRun(2, 5, kinds=[])]  # a pile that failed to settle: no attempt
    rows = success_by_attempt(runs)
    assert [(r["attempt"], r["successes"], r["n"]) for r in rows] == [(1, 1, 2), (2, 1, 2), (3, 1, 1)]
    assert rows[0]["value"] == 0.5 and rows[0]["ci95"] == [round(x, 3) for x in wilson_interval(1, 2)]
    assert sum(r["n"] for r in rows) == sum(len(r.kinds) for r in runs)  # every attempt counted once
    assert describe_success_by_attempt(rows) == "1: 1 / 2, 2: 1 / 2, 3: 1 / 1"
    assert tray_metrics(runs, ["gear"])["success_by_attempt"] == rows and success_by_attempt([]) == []


def test_success_by_score_bins_the_attempts_by_the_policys_own_score_and_ranks_them_as_a_pair_count():
    from warpick.evaluate import TrayRun
    from warpick.metrics import describe_success_by_score, success_by_score, tray_metrics

    rng = np.random.default_rng(4)
    runs = []
    for t in range(12):
        scores = rng.uniform(0, 1, size=int(rng.integers(1, 9))).round(3).tolist()
        kinds = ["success" if rng.uniform() < s else "miss" for s in scores]
        runs.append(TrayRun(t, 9, kinds=kinds, picked=kinds.count("success"), scores=scores))
    runs.append(TrayRun(12, 9, kinds=["miss"], scores=[None]))  # a policy's attempt it gave no score
    by = success_by_score(runs, bins=3)
    flat = sorted([(s, k == "success") for r in runs for s, k in zip(r.scores, r.kinds) if s is not None],
                  key=lambda t: t[0])  # ties (3 decimals) in the order given, as a stable sort
    assert by["attempts"] == len(flat) == sum(b["n"] for b in by["bins"])
    edges = np.cumsum([0] + [b["n"] for b in by["bins"]])
    for b, lo, hi in zip(by["bins"], edges[:-1], edges[1:]):  # equal counts, lowest scores first
        chunk = flat[lo:hi]
        assert abs(b["n"] - len(flat) / 3) < 1 and b["successes"] == sum(ok for _, ok in chunk)
        assert b["score_range"] == [round(chunk[0][0], 4), round(chunk[-1][0], 4)]
        assert b["ci95"] == [round(x, 3) for x in wilson_interval(b["successes"], b["n"])]
    good = [s for s, ok in flat if ok]
    bad = [s for s, ok in flat if not ok]
    pairs = sum(1.0 if g > f else 0.5 if g == f else 0.0 for g in good for f in bad)  # brute force
    assert by["auc"] == round(pairs / (len(good) * len(bad)), 3)
    lo, hi = by["auc_ci95_trays"]
    assert lo <= by["auc"] <= hi
    assert describe_success_by_score(by).endswith(f"AUC {by['auc']:.2f} ({lo:.2f}-{hi:.2f})")
    assert tray_metrics(runs, ["gear"])["success_by_score"] == success_by_score(runs)
    # Results stored before the scores were kept, and a policy that scores nothing: no breakdown.
    assert success_by_score(runs + [TrayRun(13, 9, kinds=["miss"])]) is None
    assert success_by_score([TrayRun(0, 9, kinds=["miss"], scores=[None])]) is None


def test_tray_bootstrap_leaves_out_resamples_without_a_trial():
    """A type tried on 2 of 60 trays and always with success: the interval is 1-1, not pulled to 0
    by the resamples that drew neither tray."""
    trials = np.zeros(60, int)
    trials[[3, 40]] = 1
    assert tray_bootstrap_interval(trials, trials) == (1.0, 1.0)


def test_part_at_reads_the_instance_image_under_the_grasp():
    from warpick.camera import OrthoCamera
    from warpick.evaluate import part_at
    from warpick.grasps import Grasp

    camera = OrthoCamera(10, 10, 0.01, position_m=(0.0, 0.0, 0.5))
    ids = np.full((10, 10), -1, dtype=np.int32)
    u, v = np.rint(camera.world_to_pixel(np.array([0.02, -0.03, 0.0]))).astype(int)
    ids[v, u] = 2
    ids[0, 0] = 7  # a tray instance (past the parts)
    assert part_at(ids, camera, Grasp(0.02, -0.03, 0.0), 3) == 2
    assert part_at(ids, camera, Grasp(0.0, 0.0, 0.0), 3) == -1
    corner = camera.pixel_to_world(np.array([0.0]), np.array([0.0]), 0.5)[0]
    assert part_at(ids, camera, Grasp(float(corner[0]), float(corner[1]), 0.0), 3) == -1
    assert part_at(ids, camera, Grasp(1.0, 1.0, 0.0), 3) == -1  # outside the image
