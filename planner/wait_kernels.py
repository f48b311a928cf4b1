"""The minimal-wait search of :meth:`thermal.ThermalModel.min_wait` as one numba call.

A planner asks for a minimal wait some 25,000 times per antenna search, and each answer tries
about six candidate waits, every one a kernel call with some thirty arguments plus the
Python that sets it up: the calls, not the stepping, were most of the time (antenna A* on the
25-cell proxy: a pass is one or two explicit steps of ~600 cells). :func:`min_wait_steps`
runs the same candidate sequence (secant steps, then regula falsi) over the same explicit
steps -- :func:`thermal_kernels.run_pass`, called in the same order on the same arrays -- and
keeps the same energy and clock bookkeeping, so its answer and the state after the pass are
the Python search's to the bit. Its reference is that Python search
(``ThermalModel.min_wait`` with ``kernel=False``), which also takes the cases this kernel
leaves to it (a candidate on the fast cooling path or on a whole number of steps).

No ``fastmath`` here: the scalar search must round exactly as Python does.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .thermal_kernels import run_pass

#: :func:`min_wait_steps` statuses: the wait was found, no wait is enough, a candidate
#: needs what only the Python search does (the caller then runs it), or the wait is proven
#: longer than the caller wants
FOUND, NEVER, FALLBACK, BEATEN = 0, 1, 2, 3


@numba.njit(cache=True)
def _split(seconds, dt_max):  # noqa: ANN001, ANN202
    """``ThermalModel._split``: whole steps of ``dt_max`` and the remainder."""
    whole = math.floor(seconds / dt_max)
    rest = seconds - whole * dt_max
    if rest < 0:
        whole, rest = whole - 1, rest + dt_max
    return int(whole), rest


@numba.njit(cache=True)
def min_wait_steps(
    padded, scratch, wx, wy, watch, masked, ta,
    time_s, deposited_j, lost_j, capacity,
    dt_max, r_full, decay_full, rad_full, r0, beta, kappa, fast_from_s, radiation,
    n, r, decay, rad, ptr, index, weight, amount, duration,
    t_upper, f_lo, hi, bound, res, beaten, offset,
):  # fmt: skip  # noqa: ANN001, ANN201
    """The candidate loop and the refinement of ``min_wait`` after its first candidate (no
    wait, excess ``f_lo`` > 0) and its bound, from the state (``padded``, its links and its
    bookkeeping ``time_s``, ``deposited_j``, ``lost_j``) with the pass's kernel arguments;
    ``BEATEN`` once an infeasible candidate ``lo`` has ``lo + offset >= beaten`` (the
    caller's give-up rule, ``min_wait``'s ``beaten_s`` and ``offset_s``).

    Returns ``(status, wait, field, time_s, deposited_j, lost_j, max_c, peak)``: the wait,
    and the state after it and the pass (its padded field and bookkeeping) with the pass's
    peak, when ``status`` is ``FOUND``.
    """
    # the states after so many whole steps of dt_max, each continuing the longest before it
    levels = [0]
    fields = [padded]
    times = [time_s]
    deps = [deposited_j]
    losts = [lost_j]
    # run_pass's empty arguments: no per-step record, no further masks, no deposit
    none = (np.zeros(0), np.zeros((0, 1, 1)), np.zeros((0, 0)), np.zeros(1, dtype=np.int64),
            np.zeros(0, dtype=np.int64))  # fmt: skip
    kept_states = (levels, fields, times, deps, losts)
    fixed = (
        none, scratch, wx, wy, watch, masked, ta, capacity, dt_max, r_full, decay_full,
        rad_full, r0, beta, kappa, fast_from_s, radiation, n, r, decay, rad, ptr, index,
        weight, amount, duration, t_upper,
    )  # fmt: skip
    best = padded
    best_time = best_dep = best_lost = best_max = best_peak = 0.0

    lo = 0.0
    f_hi = 0.0
    status = NEVER
    for _ in range(64):
        f_hi, out, t_c, d_c, l_c, m_c, p_c, ok = _candidate(hi, kept_states, fixed)
        if not ok:
            return FALLBACK, hi, padded, 0.0, 0.0, 0.0, 0.0, 0.0
        if f_hi <= 0:
            best, best_time, best_dep, best_lost, best_max, best_peak = out, t_c, d_c, l_c, m_c, p_c
            status = FOUND
            break
        step = 2 * hi
        if f_hi < f_lo:
            step = min(step, hi + 1.1 * (hi - lo) * f_hi / (f_lo - f_hi))
        lo, f_lo = hi, f_hi
        if lo + offset >= beaten:
            return BEATEN, math.inf, padded, 0.0, 0.0, 0.0, 0.0, 0.0
        if hi >= bound:
            hi = max(step, hi + res)
        else:
            hi = min(max(step, hi + res), bound)
    if status == NEVER:
        return NEVER, math.inf, padded, 0.0, 0.0, 0.0, 0.0, 0.0
    # regula falsi (Illinois), as ThermalModel._falsi
    kept = 0
    while hi - lo > res:
        x = lo + (hi - lo) * f_lo / (f_lo - f_hi)
        x = min(max(x, lo + res / 2), hi - res / 2)
        f_x, out, t_c, d_c, l_c, m_c, p_c, ok = _candidate(x, kept_states, fixed)
        if not ok:
            return FALLBACK, x, padded, 0.0, 0.0, 0.0, 0.0, 0.0
        if f_x <= 0:
            hi, f_hi = x, f_x
            best, best_time, best_dep, best_lost, best_max, best_peak = out, t_c, d_c, l_c, m_c, p_c
            if kept == -1:
                f_lo /= 2
            kept = -1
        else:
            lo, f_lo = x, f_x
            if lo + offset >= beaten:
                return BEATEN, math.inf, padded, 0.0, 0.0, 0.0, 0.0, 0.0
            if kept == 1:
                f_hi /= 2
            kept = 1
    return FOUND, hi, best, best_time, best_dep, best_lost, best_max, best_peak


@numba.njit(cache=True)
def _candidate(wait, kept_states, fixed):  # noqa: ANN001, ANN202
    """One candidate of ``min_wait``'s ``excess``: cool on from the longest kept whole-step
    state not past the wait (keeping the new one), then the remainder step and the pass.
    Returns ``(excess, field, time_s, deposited_j, lost_j, max_c, peak, ok)``; ``ok`` false
    for a candidate the Python search runs otherwise (fast path, no remainder)."""
    levels, fields, times, deps, losts = kept_states
    (
        none, scratch, wx, wy, watch, masked, ta, capacity, dt_max, r_full, decay_full,
        rad_full, r0, beta, kappa, fast_from_s, radiation, n, r, decay, rad, ptr, index,
        weight, amount, duration, t_upper,
    ) = fixed  # fmt: skip
    no_history, no_masks, no_extra, no_ptr, no_index = none
    whole, rest = _split(wait, dt_max)
    if rest <= 0 or not (radiation or wait < fast_from_s):
        return 0.0, fields[0], 0.0, 0.0, 0.0, 0.0, 0.0, False
    k = 0
    for j in range(len(levels)):
        if levels[j] <= whole and levels[j] > levels[k]:
            k = j
    start = levels[k]
    if start < whole:
        steps = whole - start
        cooled = np.empty_like(fields[k])
        loss, last_max, _, _, _, _ = run_pass(
            fields[k], cooled, scratch, no_history, wx, wy, watch, masked, no_masks,
            no_extra, ta, steps, r_full, decay_full, rad_full, 0, 0.0, 0.0, 0.0,
            0, 0.0, 0.0, 0.0, no_ptr, no_index, no_history, 0.0,
        )  # fmt: skip
        levels.append(whole)
        fields.append(cooled)
        times.append(times[k] + steps * dt_max)
        deps.append(deps[k] + 0.0)
        losts.append(losts[k] + loss * capacity)
        k = len(levels) - 1
    out = np.empty_like(fields[k])
    cool_loss, cool_max, deposited, loss, last_max, peak = run_pass(
        fields[k], out, scratch, no_history, wx, wy, watch, masked, no_masks, no_extra,
        ta, 0, r_full, decay_full, rad_full, 1, r0 * rest, math.exp(-beta * rest),
        kappa * rest, n, r, decay, rad, ptr, index, weight, amount,
    )  # fmt: skip
    peak = cool_max if cool_max > peak else peak
    t = times[k] + rest + duration
    d = deps[k] + 0.0 + deposited * capacity
    lost = losts[k] + cool_loss * capacity + loss * capacity
    return peak - t_upper, out, t, d, lost, last_max, peak, True
