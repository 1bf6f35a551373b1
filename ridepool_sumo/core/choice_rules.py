"""The matching policies' choices among a request's candidates, compiled for the step loop.

A policy that can say its choice as one of these rules (:meth:`~ridepool_sumo.policies.base.MatchingPolicy.choice_rule`)
is matched in the compiled loop of :mod:`.match_step`; each rule makes, number for number, the
choice and the decision record its policy's ``choose`` makes in Python (ties, NaNs, sums: numpy's
pairwise summation), which tests check against each other.

- least cost increase (myopic, NM-beta): argmin of c(v, ξ') - c(v, ξ);
- NM-RL (paper Eqs. 5-7, :mod:`ridepool_sumo.policies.nm_rl`): argmax of
  λ·(c(ξ) - c(ξ')) + γ^Δt'·V(S') - γ^Δt·V(S).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

LEAST_COST_INCREASE, NM_RL = 0, 1
NM_RL_RECORD = ("score", "future_gain", "candidates_future_gain_sum", "candidates_cost_gain_sum")
"""The columns NM-RL adds to the assignments table, in its order."""


class ChoiceRule(NamedTuple):
    kind: int
    values: np.ndarray  # V(t, z), float64 (intervals, zones); NM-RL only
    node_zone: np.ndarray  # int64 (nodes,)
    lam: float
    gamma_pow: np.ndarray  # γ^0, γ^1, ... as numpy's power makes them (its pow is not libm's)
    interval_s: float


def least_cost_increase() -> ChoiceRule:
    return ChoiceRule(LEAST_COST_INCREASE, np.zeros((1, 1)), np.zeros(1, np.int64), 0.0, np.ones(1), 1.0)


def nm_rl(values: np.ndarray, node_zone: np.ndarray, lam: float, gamma: float, interval_s: float) -> ChoiceRule:
    """γ's powers for up to four days of intervals ahead: a plan ends within its day and the drain."""
    powers = gamma ** np.arange(4 * len(values), dtype=np.float64)
    return ChoiceRule(
        NM_RL, np.ascontiguousarray(values, np.float64), np.asarray(node_zone, np.int64), lam, powers, interval_s
    )


@numba.njit(cache=True)
def _block_sum(a, lo, n):
    """numpy's sum of at most 128 contiguous float64: eight running sums from eight elements on."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True, inline="always")
def _first_half(n):
    return n // 2 - (n // 2) % 8


@numba.njit(cache=True)
def pairwise_sum(a, lo, n):
    """``a[lo:lo + n].sum()`` as numpy sums a contiguous float64 array: above 128 elements the sum
    of the halves (the first a multiple of 8 long), else :func:`_block_sum`. The halving is walked
    with a stack of its own: numba's cache cannot hold a recursive function."""
    frame_lo = np.empty(64, np.int64)
    frame_n = np.empty(64, np.int64)
    left = np.empty(64)  # a frame's first half's sum, once its stage is 1
    stage = np.zeros(64, np.int8)
    frame_lo[0], frame_n[0], top = lo, n, 0
    while True:
        f = top
        if frame_n[f] > 128:  # into its first half
            top = f + 1
            frame_lo[top], frame_n[top], stage[top] = frame_lo[f], _first_half(frame_n[f]), 0
            continue
        value = _block_sum(a, frame_lo[f], frame_n[f])
        while True:  # hand the value up
            if f == 0:
                return value
            parent = f - 1
            if stage[parent] == 0:  # its first half: on to its second, in this frame
                left[parent], stage[parent] = value, 1
                half = _first_half(frame_n[parent])
                frame_lo[f], frame_n[f], stage[f] = frame_lo[parent] + half, frame_n[parent] - half, 0
                top = f
                break
            value = left[parent] + value
            f = parent


@numba.njit(cache=True, inline="always")
def _interval(t, interval_s, n_intervals):
    return min(max(int(np.floor(t / interval_s)), 0), n_intervals - 1)


@numba.njit(cache=True)
def choose(rule, now, count, outs, scratch, record, k):
    """Index of the chosen of ``count`` candidates (the search's ``outs``); NM-RL writes its
    decision record (:data:`NM_RL_RECORD`) into ``record[:, k]``. Ties and NaNs as ``np.argmin`` /
    ``np.argmax``: the first."""
    out_v, out_i, out_j, out_cb, out_ca, out_enb, out_etb, out_ena, out_eta = outs
    score = scratch[0]
    if rule.kind == LEAST_COST_INCREASE:
        for q in range(count):
            score[q] = out_ca[q] - out_cb[q]
    else:
        future, gain = scratch[1], scratch[2]
        n_int = rule.values.shape[0]
        k_now = np.floor(now / rule.interval_s)
        for q in range(count):
            dt_before = int(np.floor(out_etb[q] / rule.interval_s) - k_now)
            dt_after = int(np.floor(out_eta[q] / rule.interval_s) - k_now)
            if dt_after >= len(rule.gamma_pow):
                raise ValueError("a plan ends more than four days ahead")
            v_before = rule.values[_interval(out_etb[q], rule.interval_s, n_int), rule.node_zone[out_enb[q]]]
            v_after = rule.values[_interval(out_eta[q], rule.interval_s, n_int), rule.node_zone[out_ena[q]]]
            future[q] = rule.gamma_pow[dt_after] * v_after - rule.gamma_pow[dt_before] * v_before
            gain[q] = out_cb[q] - out_ca[q]
            score[q] = -(rule.lam * gain[q] + future[q])  # the largest gain is the least of its negation
    best = 0
    for q in range(1, count):
        if np.isnan(score[best]):
            break
        if score[q] < score[best] or np.isnan(score[q]):
            best = q
    if rule.kind == NM_RL:
        record[0, k] = -score[best]
        record[1, k] = scratch[1][best]
        record[2, k] = pairwise_sum(scratch[1], 0, count)
        record[3, k] = pairwise_sum(scratch[2], 0, count)
    return best
