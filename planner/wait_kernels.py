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

:func:`least_wait` is the adaptive planner's whole wait in one call: for each tried lane the
travel's cooling, the first candidate and this search, where they were some eighteen kernel
calls and their Python per wait (``LocalPlanner._least_wait``, its reference).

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
def _wait_steps(seconds, dt_max, r0, beta, kappa):  # noqa: ANN001, ANN202
    """A wait's explicit steps as ``ThermalModel._explicit`` makes them: the whole steps of
    ``dt_max``, then 0 or 1 remainder step and its coefficients ``(r, decay, rad)``.
    Returns ``(whole, n_rem, r_rem, decay_rem, rad_rem)``."""
    whole, rest = _split(seconds, dt_max)
    n_rem = 1 if rest > 0 else 0
    r_rem = r0 * rest if n_rem else 0.0
    decay_rem = math.exp(-beta * rest) if n_rem else 0.0
    rad_rem = kappa * rest if n_rem else 0.0
    return whole, n_rem, r_rem, decay_rem, rad_rem


@numba.njit(cache=True)
def losing_from(beaten, offset):  # noqa: ANN001, ANN201
    """A wait from which on no wait beats ``beaten`` (``w + offset >= beaten`` in floating
    point): ``beaten - offset``, stepped up an ulp at a time until it loses, so the shortest
    such wait or an ulp above it (``ThermalModel.min_wait``'s give-up, here and there)."""
    wait = beaten - offset
    while wait + offset < beaten:
        wait = np.nextafter(wait, math.inf)
    return wait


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
    caller's give-up rule, ``min_wait``'s ``beaten_s`` and ``offset_s``), the shortest such
    wait tried first when the first candidate ``hi`` lies beyond it.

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

    # ThermalModel.min_wait's give-up before a first candidate the caller cannot use
    losing = losing_from(beaten, offset)
    if losing < hi:
        f_losing, _, _, _, _, _, _, ok = _candidate(losing, kept_states, fixed)
        if not ok:
            return FALLBACK, losing, padded, 0.0, 0.0, 0.0, 0.0, 0.0
        if f_losing > 0:
            return BEATEN, math.inf, padded, 0.0, 0.0, 0.0, 0.0, 0.0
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


@numba.njit(cache=True)
def least_wait(
    padded, scratch, ambient, wx, wy, watch, masked, ta,
    time_s, deposited_j, lost_j, max_c, capacity,
    dt_max, r_full, decay_full, rad_full, r0, beta, kappa, fast_from_s, radiation,
    pids, travels, pass_n, pass_coef, pass_at, ptrs, indexes, weights, rises,
    t_upper, res, guess_rate,
):  # fmt: skip  # noqa: ANN001, ANN201
    """``LocalPlanner._least_wait`` with ``ThermalModel.min_wait`` for each lane, in one call:
    of the passes ``pids`` (the tried lanes in tour order, each ``travels[j]`` s away; the
    passes as :func:`tour_kernels.run_steps` reads them), the one that is safe soonest after
    a wait from the state (``padded``, its links and bookkeeping). The same steps in the same
    order: each lane's travel cooled (``_Timeline.ready``), its first candidate (the pass
    with no wait), the lanes sorted by the guessed wait, then each lane's search given up
    once it cannot beat the best, with the ambient rise run from ``ambient`` (the sheet at
    ambient) and the bound as ``min_wait`` computes them. ``rises[b]``: pass ``b``'s ambient
    rise with these links, NaN until known (filled here; the caller clears it when the links
    change, as ``_ambient_rise`` caches it per link pattern).

    Returns ``(status, j, wait, field, time_s, deposited_j, lost_j, max_c, peak, cooled_max)``:
    ``FOUND`` with the lane, its wait and the state after the wait and the pass, with its
    peak, and the maximum of the state cooled by the wait (the planner's delay step; NaN for
    a wait on the fast cooling path); ``NEVER`` when no lane is safe after any wait;
    ``FALLBACK`` when a travel or a candidate needs what only the Python search does (the
    caller then runs it).
    """
    k = len(pids)
    shape = padded.shape
    none = np.zeros(0)
    no_masks = np.zeros((0, 1, 1))
    no_extra = np.zeros((0, 0))
    no_ptr = np.zeros(1, dtype=np.int64)
    no_index = np.zeros(0, dtype=np.int64)
    readies = np.empty((k, shape[0], shape[1]))
    firsts = np.empty((k, shape[0], shape[1]))
    # per lane: the travelled state's and the first candidate's bookkeeping, and the guess
    ready_of = np.empty((k, 4))
    first_of = np.empty((k, 5))
    keys = np.empty(k)
    for j in range(k):
        b = pids[j]
        tr = travels[j]
        n = pass_n[b]
        coef = pass_coef[b]
        p0, e0 = pass_at[b, 0], pass_at[b, 1]
        if tr > 0:  # ThermalModel.cool: the explicit steps of the travel
            if not (radiation or tr < fast_from_s):
                return FALLBACK, 0, 0.0, padded, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            whole, n_rem, r_rem, decay_rem, rad_rem = _wait_steps(tr, dt_max, r0, beta, kappa)
            loss, last_max, _, _, _, _ = run_pass(
                padded, readies[j], scratch, none, wx, wy, watch, masked, no_masks, no_extra,
                ta, whole, r_full, decay_full, rad_full, n_rem, r_rem, decay_rem, rad_rem,
                0, 0.0, 0.0, 0.0, no_ptr, no_index, none, 0.0,
            )  # fmt: skip
            ready_of[j, 0] = time_s + tr
            ready_of[j, 1] = deposited_j + 0.0
            ready_of[j, 2] = lost_j + loss * capacity
            ready_of[j, 3] = last_max
        else:
            readies[j] = padded
            ready_of[j, 0] = time_s
            ready_of[j, 1] = deposited_j
            ready_of[j, 2] = lost_j
            ready_of[j, 3] = max_c
        # ThermalModel.scan of the travelled state: the first candidate
        _, _, dep, loss, last_max, peak = run_pass(
            readies[j], firsts[j], scratch, none, wx, wy, watch, masked, no_masks, no_extra,
            ta, 0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, n, coef[0], coef[1], coef[2],
            ptrs[p0 : p0 + n + 1], indexes[e0:], weights[e0:], coef[3],
        )  # fmt: skip
        first_of[j, 0] = ready_of[j, 0] + coef[4]
        first_of[j, 1] = ready_of[j, 1] + dep * capacity
        first_of[j, 2] = ready_of[j, 2] + loss * capacity
        first_of[j, 3] = last_max
        first_of[j, 4] = peak if peak > ready_of[j, 3] else ready_of[j, 3]
        keys[j] = tr + (first_of[j, 4] - t_upper) / guess_rate
    order = np.arange(k)
    for q in range(1, k):  # by (guess, tour index), as the Python sort
        j = order[q]
        p = q
        while p > 0 and keys[order[p - 1]] > keys[j]:
            order[p] = order[p - 1]
            p -= 1
        order[p] = j
    best_j, best_wait, best_tr = 0, math.inf, 0.0
    best = padded
    best_of = np.zeros(5)
    spare = np.empty_like(padded)
    last_found = -1  # the lane of the last search that found its wait (min_wait's memo)
    for q in range(k):
        j = order[q]
        tr = travels[j]
        b = pids[j]
        n = pass_n[b]
        coef = pass_coef[b]
        p0, e0 = pass_at[b, 0], pass_at[b, 1]
        ptr, index, weight = ptrs[p0 : p0 + n + 1], indexes[e0:], weights[e0:]
        total = best_wait + best_tr
        beaten = total if j > best_j else np.nextafter(total, np.inf)
        f_lo = first_of[j, 4] - t_upper
        wait = math.inf
        field = padded
        found = np.zeros(5)
        if f_lo <= 0:
            wait = 0.0
            field = firsts[j]
            found[:] = first_of[j]
        else:
            rise = rises[b]
            if math.isnan(rise):
                # ThermalModel._ambient_rise: the pass from a sheet at ambient, these links
                _, _, _, _, _, rise_peak = run_pass(
                    ambient, spare, scratch, none, wx, wy, watch, masked, no_masks, no_extra,
                    ta, 0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0.0, n, coef[0], coef[1], coef[2],
                    ptr, index, weight, coef[3],
                )  # fmt: skip
                top = rise_peak if rise_peak > ta else ta
                rise = top - ta
                if 0.0 > rise:
                    rise = 0.0
                rises[b] = rise
            room = t_upper - ta - rise
            if room > 0:
                bound = math.inf
                if beta > 0:
                    excess_c = ready_of[j, 3] - ta
                    larger = room if room > excess_c else excess_c
                    bound = math.log(larger / room) / beta
                    if res > bound:
                        bound = res
                hi = f_lo / guess_rate
                if res > hi:
                    hi = res
                if bound < hi:
                    hi = bound
                if not 0.0 + tr >= beaten:
                    status, w, out, t_c, d_c, l_c, m_c, p_c = min_wait_steps(
                        readies[j], scratch, wx, wy, watch, masked, ta, ready_of[j, 0],
                        ready_of[j, 1], ready_of[j, 2], capacity, dt_max, r_full,
                        decay_full, rad_full, r0, beta, kappa, fast_from_s, radiation,
                        n, coef[0], coef[1], coef[2], ptr, index, weight, coef[3], coef[4],
                        t_upper, f_lo, hi, bound, res, beaten, tr,
                    )  # fmt: skip
                    if status == FALLBACK:
                        return FALLBACK, 0, 0.0, padded, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
                    if status == FOUND:
                        last_found = j
                        wait = w
                        field = out
                        found[0] = t_c
                        found[1] = d_c
                        found[2] = l_c
                        found[3] = m_c
                        found[4] = p_c
        mine = wait + tr
        if mine < total or (mine == total and j < best_j):
            best_j, best_wait, best_tr = j, wait, tr
            best = field
            best_of = found
    if math.isinf(best_wait):
        return NEVER, 0, math.inf, padded, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    cooled_max = math.nan
    if best_wait > 0 and (radiation or best_wait < fast_from_s):  # ThermalModel.cool
        whole, n_rem, r_rem, decay_rem, rad_rem = _wait_steps(best_wait, dt_max, r0, beta, kappa)
        _, cooled_max, _, _, _, _ = run_pass(
            padded, spare, scratch, none, wx, wy, watch, masked, no_masks, no_extra, ta,
            whole, r_full, decay_full, rad_full, n_rem, r_rem, decay_rem, rad_rem,
            0, 0.0, 0.0, 0.0, no_ptr, no_index, none, 0.0,
        )  # fmt: skip
    if best_wait > 0 and best_j != last_found:
        # the planner's travel_scan after the wait finds min_wait's memo only for the last
        # search that found one; otherwise it runs the wait and the pass in one call, whose
        # sums are associated otherwise than the search's (the same field, another ulp)
        b = pids[best_j]
        n = pass_n[b]
        coef = pass_coef[b]
        p0, e0 = pass_at[b, 0], pass_at[b, 1]
        whole, n_rem, r_rem, decay_rem, rad_rem = _wait_steps(best_wait, dt_max, r0, beta, kappa)
        best = np.empty_like(padded)
        c_loss, c_max, dep, loss, last_max, peak = run_pass(
            readies[best_j], best, scratch, none, wx, wy, watch, masked, no_masks, no_extra,
            ta, whole, r_full, decay_full, rad_full, n_rem, r_rem, decay_rem, rad_rem,
            n, coef[0], coef[1], coef[2], ptrs[p0 : p0 + n + 1], indexes[e0:], weights[e0:],
            coef[3],
        )  # fmt: skip
        best_of[0] = ready_of[best_j, 0] + best_wait + coef[4]
        best_of[1] = ready_of[best_j, 1] + 0.0 + dep * capacity
        best_of[2] = ready_of[best_j, 2] + c_loss * capacity + loss * capacity
        best_of[3] = last_max
        best_of[4] = c_max if c_max > peak else peak
    return (FOUND, best_j, best_wait, best.copy(), best_of[0], best_of[1],
            best_of[2], best_of[3], best_of[4], cooled_max)  # fmt: skip
