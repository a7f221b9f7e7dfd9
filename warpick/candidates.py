"""Which of a policy's ranked candidates to take: no repeat of a grasp that failed, no two alike,
and clear of the checks the depth image allows before a grasp is tried.

A deterministic policy facing an unchanged tray would repeat a failed grasp forever, so it takes
its best candidate that is not within 1 cm and π/16 of one (:func:`first_untried`); a sampler's
proposals are its best distinct candidates (:func:`distinct_untried`). The checks
(:func:`first_clear`, :func:`clear_distinct`) read the depth image alone: the descent check (nothing
seen lies in the open fingers' or the palm's way down: :func:`~warpick.grasps.descent_blockage_m`)
and the grip check (the closing fingers meet what they close on at most
:data:`NARROW_GRIP_SHARE` of the opening apart: :func:`~warpick.grasps.closing_contacts`).
Candidates are rows (x [m], y [m], yaw [rad]); a ``view`` is a :class:`warpick.policies.View`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .grasps import Grasp

NARROW_GRIP_SHARE = 0.5
"""The grip check's largest predicted grip width, as a share of the fingers' opening (30 mm of a
planner's 60 mm; 29 mm of the 58 mm the index opens to in the demo parts' bins): the width between the first surfaces the closing fingers meet at the tips' target
height (:func:`warpick.grasps.closing_contacts`). Set from the default gripper's misses on the
demo parts, where the fingers ride over a wide part's top: of 1,264 trials aimed by the ranker of
``make ranker-onpolicy`` with the descent check, 0.89 of those predicted 20-30 mm wide succeeded
against 0.67 at 30-40 mm (README, "What the ranker's misses are")."""


def _near(a_xy_yaw: np.ndarray, b_xy_yaw: np.ndarray, radius_m: float, yaw_tolerance_rad: float) -> np.ndarray:
    """[A, B] bool: candidate a within ``radius_m`` of b and within ``yaw_tolerance_rad`` of its yaw (modulo π)."""
    near = np.hypot(a_xy_yaw[:, None, 0] - b_xy_yaw[None, :, 0], a_xy_yaw[:, None, 1] - b_xy_yaw[None, :, 1]) <= radius_m
    dyaw = np.abs(np.remainder(a_xy_yaw[:, None, 2] - b_xy_yaw[None, :, 2] + math.pi / 2, math.pi) - math.pi / 2)
    return near & (dyaw <= yaw_tolerance_rad)


def first_untried(candidates_xy_yaw: np.ndarray, order: np.ndarray, failed: Sequence[Grasp], *,
                  radius_m: float = 0.01, yaw_tolerance_rad: float = math.pi / 16) -> int:
    """The first index in ``order`` whose candidate ([N, 3] x, y [m], yaw [rad]) is not within
    ``radius_m`` and ``yaw_tolerance_rad`` (modulo π) of a failed grasp; ``order[0]`` if all are."""
    if not failed:
        return int(order[0])
    tried = _tried(candidates_xy_yaw[order], failed, radius_m=radius_m, yaw_tolerance_rad=yaw_tolerance_rad)
    free = np.flatnonzero(~tried)
    return int(order[free[0]]) if len(free) else int(order[0])


def _tried(candidates_xy_yaw: np.ndarray, failed: Sequence[Grasp], *, radius_m: float = 0.01,
           yaw_tolerance_rad: float = math.pi / 16) -> np.ndarray:
    """[N] bool: the candidates that repeat a failed grasp (:func:`first_untried`'s rule)."""
    if not failed:
        return np.zeros(len(candidates_xy_yaw), dtype=bool)
    f = np.array([[g.x_m, g.y_m, g.yaw_rad] for g in failed])
    return _near(candidates_xy_yaw, f, radius_m, yaw_tolerance_rad).any(axis=1)


def distinct_untried(candidates_xy_yaw: np.ndarray, count: int, failed: Sequence[Grasp], *,
                     radius_m: float = 0.01, yaw_tolerance_rad: float = math.pi / 16) -> np.ndarray:
    """Indices of up to ``count`` candidates ([N, 3], best first) taken in order, each no repeat
    (:func:`first_untried`'s rule) of a failed grasp or of one taken before it; none left: the first."""
    taken: list[int] = []
    free = ~_tried(candidates_xy_yaw, failed, radius_m=radius_m, yaw_tolerance_rad=yaw_tolerance_rad)
    for i in np.flatnonzero(free):
        if taken and _near(candidates_xy_yaw[i:i + 1], candidates_xy_yaw[taken], radius_m, yaw_tolerance_rad).any():
            continue
        taken.append(int(i))
        if len(taken) == count:
            break
    return np.array(taken or [0], dtype=int)


def as_grasp(xy_yaw, opening_m: float) -> Grasp:
    """A candidate row (x [m], y [m], yaw [rad]) as a grasp opened to ``opening_m`` [m]."""
    return Grasp(float(xy_yaw[0]), float(xy_yaw[1]), float(xy_yaw[2]), opening_m)


_INDEX_AFTER = 16
"""Candidates :func:`first_clear` checks on the whole image before it indexes the pixels
(:class:`~warpick.grasps.PixelIndex`): indexing a 500 x 500 image costs about as much as
checking that many candidates on it."""


_SCREEN_CHUNK = 256
"""Candidates :func:`~warpick.grasps.screen_checks` screens at once, past the first checks."""


def check_grasp(points_m: np.ndarray, grasp: Grasp, scene, rule: dict, *, descent: bool = True,
                grip: bool = True) -> tuple[bool, bool]:
    """(clear, narrow) of one grasp on the depth image's world points ``points_m`` [..., 3] (all of
    them, or those near the grasp), the tips aimed by the descent ``rule``: ``clear``, with
    ``descent``, the image does not show its descent blocked
    (:func:`~warpick.grasps.descent_blockage_m` <= 0); ``narrow``, with ``grip``, the closing
    fingers meet what they close on at most :data:`NARROW_GRIP_SHARE` of ``grasp.opening_m`` apart
    (:func:`~warpick.grasps.closing_contacts`; nothing met fails), read only when clear. A check
    not asked for passes."""
    from .grasps import closing_contacts, descent_blockage_m

    if descent and descent_blockage_m(points_m, grasp, scene, **rule) > 0.0:
        return False, False
    if not grip:
        return True, True
    width_m, _ = closing_contacts(points_m, grasp, scene, **rule)
    return True, bool(width_m <= NARROW_GRIP_SHARE * grasp.opening_m)  # NaN (nothing met) fails


def _clear(view, candidates_xy_yaw: np.ndarray, order: np.ndarray, *, opening_m: float, rule: dict,
           descent: bool, grip: bool, skip=None, wide_wanted=None):
    """Yield (k, narrow) for each candidate ([N, 3] x, y [m], yaw [rad]) in ``order`` that repeats
    no failed grasp, is not ``skip(k)`` (checked before the image is read) and, with ``descent``,
    whose descent the depth does not show blocked; ``narrow``: with ``grip``, the closing fingers
    meet what they close on at most :data:`NARROW_GRIP_SHARE` of the opening apart (always True
    without). ``wide_wanted()``: whether the caller still wants the candidates that are not narrow
    (None: always). The checks of :func:`first_clear`, one candidate at a time; past the first
    :data:`_INDEX_AFTER`, the candidates are screened together first
    (:func:`~warpick.grasps.screen_checks`, which never fails a candidate the full check passes),
    and what the screen fails is not checked again: the outcome is the same."""
    from .grasps import PixelIndex, footprint_reach_m, screen_checks

    tried = _tried(candidates_xy_yaw, view.failed)
    pixels, half_m = None, footprint_reach_m(view.scene.gripper, opening_m) + rule["centre_radius_m"]
    screen = descent and hasattr(view.camera, "world_to_pixel") and np.ndim(view.points_m) == 3
    screened: dict[int, tuple[bool, bool]] = {}  # candidate -> (surely blocked, surely wide)
    max_width_m = NARROW_GRIP_SHARE * opening_m if grip else None
    checked = 0
    for position, k in enumerate(order):
        if tried[k] or (skip is not None and skip(k)):
            continue
        if pixels is None and checked >= _INDEX_AFTER:  # most often an early one passes; past them, index the pixels once
            pixels = PixelIndex(view.points_m)
        blocked = wide = False
        if pixels is not None and screen:
            if int(k) not in screened:  # screen the next candidates together: most fail
                chunk = np.asarray(order[position:position + _SCREEN_CHUNK], dtype=int)
                flags = screen_checks(view.points_m, candidates_xy_yaw[chunk], view.camera, view.scene, opening_m,
                                      max_width_m=max_width_m, pixels=pixels, **rule)
                screened.update(zip(chunk.tolist(), zip(*(f.tolist() for f in flags))))
            blocked, wide = screened[int(k)]
            if blocked or (wide and wide_wanted is not None and not wide_wanted()):
                continue
        grasp = as_grasp(candidates_xy_yaw[k], opening_m)
        checked += 1
        # the only pixels either check reads
        points_m = view.points_m if pixels is None else pixels.near(grasp.x_m, grasp.y_m, half_m)
        clear, narrow = check_grasp(points_m, grasp, view.scene, rule, descent=descent, grip=grip and not wide)
        if clear:
            yield int(k), narrow and not wide


def first_clear(view, candidates_xy_yaw: np.ndarray, order: np.ndarray, *, opening_m: float, rule: dict,
                default: int, descent: bool = True, grip: bool = False) -> int:
    """The first candidate ([N, 3] x, y [m], yaw [rad]) in ``order`` that repeats no failed grasp
    (:func:`first_untried`'s rule) and passes the checks asked for, fingers opened to ``opening_m``
    [m] and the tips aimed by the descent ``rule``: ``descent``, the depth does not show its descent
    blocked (:func:`~warpick.grasps.descent_blockage_m` <= 0); ``grip``, the closing fingers meet
    what they close on at most :data:`NARROW_GRIP_SHARE` of the opening apart
    (:func:`~warpick.grasps.closing_contacts`; nothing met fails). When no untried candidate
    passes both, the first that passes the descent check alone; none: ``default``. Checked one by
    one: most often an early one passes."""
    clear_descent = None
    for k, narrow in _clear(view, candidates_xy_yaw, order, opening_m=opening_m, rule=rule, descent=descent,
                            grip=grip, wide_wanted=lambda: clear_descent is None):
        if narrow:
            return k
        if clear_descent is None:
            clear_descent = k
    return default if clear_descent is None else clear_descent


def clear_distinct(view, candidates_xy_yaw: np.ndarray, count: int, *, opening_m: float, rule: dict,
                   descent: bool = True, grip: bool = False, radius_m: float = 0.01,
                   yaw_tolerance_rad: float = math.pi / 16) -> np.ndarray:
    """Indices of up to ``count`` candidates ([N, 3], best first) taken in order that pass the
    checks asked for (:func:`first_clear`'s, both of them where both are asked), each no repeat
    (:func:`first_untried`'s rule) of a failed grasp or of one taken before it: the first
    ``count`` choices the checked policy would make one after the other, were each to fail.
    Empty when none passes."""
    taken: list[int] = []

    def near_taken(k) -> bool:
        return bool(taken) and bool(_near(candidates_xy_yaw[k:k + 1], candidates_xy_yaw[taken], radius_m,
                                          yaw_tolerance_rad).any())

    for k, narrow in _clear(view, candidates_xy_yaw, np.arange(len(candidates_xy_yaw)), opening_m=opening_m,
                            rule=rule, descent=descent, grip=grip, skip=near_taken, wide_wanted=lambda: False):
        if narrow:
            taken.append(k)
            if len(taken) == count:
                break
    return np.array(taken, dtype=int)
