"""The adaptive local planner's plain steps in one numba call.

Most steps of an adaptive edge take a pass on a lane that stays open: no cut completes, no
crease finishes, nothing opens, nobody waits. Such a step is the tour's offer (the lane
visited last if open, then the next lanes in rotation), the tries in that order (travel and
pass, :func:`thermal_kernels.run_pass`, stopped above ``T_u``) and the bookkeeping of the
lane and the clock: a few µs of arithmetic on the 25-cell proxy under some ten µs of Python.
:func:`run_steps` runs them back to back (antenna A*: 76,000 of its 125,000 steps, ~2.6 µs
each, in ~21,000 calls) and stops at the first step that
is not plain -- it leaves that step to the planner, with its try already run when a lane's
last pass was chosen -- or when it needs a pass it was not given yet. It times the travel
moves itself, with CPython's ``math.hypot`` (:func:`_hypot`): a table of them filled from
Python took a kernel exit and a refill per lane opened since its row was made (dome of 1007
triangles: 43,000 exits, 2.4 M entries asked for).

Its reference is ``LocalPlanner._advance`` without it (``compiled=False``): the same offers,
the same ``run_pass`` calls on the same arrays in the same order, the same sums in the same
order, so the steps, decisions and states are that Python loop's to the bit (no ``fastmath``
here). The lane layout is the tour's (``local_planner._Tour``): sorted ints whose low
``ident_bits`` bits are the cut or crease id.
"""

from __future__ import annotations

import math
import sys

import numba
import numpy as np

from .thermal_kernels import run_pass
from .wait_kernels import _wait_steps

#: :func:`run_steps` statuses: the step budget is spent; no try was safe (the planner waits);
#: a lane's last pass was chosen (its try's result is returned); the planner must run this
#: step itself (a travel on the fast cooling path or that :func:`_hypot` leaves to Python,
#: or a pass of no length); a pass is missing (the planner adds it and calls again)
SPENT, WAIT, LAST, PYTHON, MISSING_PASS = 0, 1, 2, 3, 4


#: Veltkamp's splitter, 2**27 + 1: ``t - (t - x)`` with ``t = x * _SPLIT`` is ``x``'s upper half
_SPLIT = 134217729.0
#: CPython's ``math.hypot`` changed in 3.12 (squares by fma instead of Veltkamp splits, two
#: compensation sums instead of three): :func:`_hypot` follows the running interpreter's
_HYPOT_3_11 = sys.version_info < (3, 12)


@numba.njit(cache=True)
def _hypot(x, y):  # noqa: ANN001, ANN202
    """``math.hypot(x, y)`` to the bit, or -1.0 where this copy does not follow it (a
    coordinate that is not finite, a subnormal larger one, or a smaller one below 2**-500 of
    it on 3.12+); the kernel leaves those steps to Python.

    CPython's ``vector_norm`` for two coordinates (``Modules/mathmodule.c``: scaling by a
    power of two, exact squares, compensated sums, a differential correction of the square
    root), which is not libm's ``hypot`` (they differ in 0.6 % of random cases): the travel
    times are the Python timeline's (``_Timeline.travel``)."""
    ax = abs(x)
    ay = abs(y)
    if not (math.isfinite(ax) and math.isfinite(ay)):
        return -1.0
    big = ay if ay > ax else ax
    small = ax if ay > ax else ay
    if big == 0.0:
        return 0.0
    _, e = math.frexp(big)
    if e < -1021:
        return -1.0
    scale = math.ldexp(1.0, -e)
    csum = 1.0
    frac1 = frac2 = frac3 = 0.0
    if _HYPOT_3_11:
        for v in (ax, ay):
            v = v * scale
            t = v * _SPLIT
            hi = t - (t - v)
            lo = v - hi
            v = hi * hi
            old = csum
            csum += v
            frac1 += (old - csum) + v
            v = 2.0 * hi * lo
            old = csum
            csum += v
            frac2 += (old - csum) + v
            frac3 += lo * lo
        h = math.sqrt(csum - 1.0 + (frac1 + frac2 + frac3))
        t = h * _SPLIT
        hi = t - (t - h)
        lo = h - hi
        v = -hi * hi
        old = csum
        csum += v
        frac1 += (old - csum) + v
        v = -2.0 * hi * lo
        old = csum
        csum += v
        frac2 += (old - csum) + v
        v = -lo * lo
        old = csum
        csum += v
        frac3 += (old - csum) + v
        v = csum - 1.0 + (frac1 + frac2 + frac3)
        return (h + v / (2.0 * h)) / scale
    if small != 0.0 and small < big * 2.0**-500:
        return -1.0  # its square's exact error would underflow (fma's would not)
    for v in (ax, ay):
        v = v * scale
        sq, err = _square(v)
        total = csum + sq
        frac1 += err
        frac2 += (csum - total) + sq
        csum = total
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    sq, err = _square(h)
    sq, err = -sq, -err
    total = csum + sq
    frac1 += err
    frac2 += (csum - total) + sq
    csum = total
    v = csum - 1.0 + (frac1 + frac2)
    h += v / (2.0 * h)
    return h / scale


@numba.njit(cache=True)
def _square(v):  # noqa: ANN001, ANN202
    """``v * v`` and its exact rounding error (Dekker's product: what ``fma(v, v, -v * v)``
    gives while nothing underflows)."""
    sq = v * v
    t = v * _SPLIT
    hi = t - (t - v)
    lo = v - hi
    return sq, lo * lo - (((sq - hi * hi) - hi * lo) - lo * hi)


@numba.njit(cache=True)
def _offer(lanes, after_last, last, limit, offered):  # noqa: ANN001, ANN202
    """``_Tour.offer`` on lane indices: the lane visited last (``last`` >= 0), if it is not
    among them, then the ``limit`` lanes after the value ``after_last``, wrapping. Fills
    ``offered`` and returns how many."""
    count = len(lanes)
    start = np.searchsorted(lanes, after_last, side="right")
    k = 0
    for q in range(start, min(start + limit, count)):
        offered[k] = q
        k += 1
    if k < limit:
        for q in range(min(limit, count) - k):
            offered[k] = q
            k += 1
    if last >= 0:
        for q in range(k):
            if offered[q] == last:
                return k
        for q in range(k, 0, -1):
            offered[q] = offered[q - 1]
        offered[0] = last
        k += 1
    return k


@numba.njit(cache=True)
def run_steps(
    field, spare, other, scratch, wx, wy, watch, masked, ta,
    lanes, left, pids, last, after_last, ident_mask, limit, here, budget,
    starts, ends, travel_speed, pass_n, pass_coef, pass_at, ptrs, indexes, weights,
    dt_max, r_full, decay_full, rad_full, r0, beta, kappa, fast_from_s, radiation,
    t_upper, clock, time_s, deposited_j, lost_j, max_c, capacity, out,
):  # fmt: skip  # noqa: ANN001, ANN201
    """Plain steps from the state (``field`` and its bookkeeping ``time_s``, ``deposited_j``,
    ``lost_j``, ``max_c``; the timeline's ``clock``) on the open ``lanes`` (sorted) with the passes
    ``left`` and the pass id ``pids`` of each, the lane index ``last`` visited last (-1: not
    open) and ``after_last`` (``_Tour``'s), the beam at the end of pass ``here``; at most
    ``budget`` of them. ``starts[b]`` and ``ends[b]`` (mm): where pass ``b`` starts and ends
    (a travel takes ``_hypot`` of the way over ``travel_speed``, as ``_Timeline.travel``
    does); ``pass_n[b]`` the steps of pass ``b`` (-1: no pass, -2: not given),
    ``pass_coef[b]`` its ``(r, decay, rad, amount, duration, clock duration)`` (the model's
    duration for ``time_s``, the planner's task duration for the clock), and its deposit
    pattern ``ptrs[p0 : p0 + n + 1]`` (offsets into ``indexes[e0:]`` and ``weights[e0:]``)
    with ``(p0, e0) = pass_at[b]``. ``spare`` and ``other`` take the steps' fields in
    turn; ``field`` is left untouched.

    Row ``s`` of ``out`` (budget, 6) receives plain step ``s``: the offered index taken, the
    travel, the start, the duration, the maximum after it and its peak; ``left`` is counted
    down in place (the caller replays the rows on its tour). Returns ``(status, steps, field,
    time_s, deposited_j, lost_j, max_c, peak, index, travel, missing)``: the state after the
    plain steps (after the chosen try for ``LAST``: then ``index``, ``travel`` and ``peak``
    are that step's), and for the ``MISSING_PASS`` status the pass to add.
    """
    offered = np.empty(limit + 1, dtype=np.int64)
    none = np.zeros(0)
    no_masks = np.zeros((0, 1, 1))
    no_extra = np.zeros((0, 0))
    cur = field
    dst = spare
    flip = 0  # which of spare and other the next step writes
    steps = 0
    while True:
        if steps == budget:
            return (SPENT, steps, cur, time_s, deposited_j,
                    lost_j, max_c, 0.0, -1, 0.0, -1)  # fmt: skip
        k = _offer(lanes, after_last, last, limit, offered)
        chosen = -1
        tr = 0.0
        c_loss = c_max = dep = loss = l_max = top = 0.0
        for j in range(k):
            b = pids[offered[j]]
            tr = _hypot(starts[b, 0] - ends[here, 0], starts[b, 1] - ends[here, 1]) / travel_speed
            if pass_n[b] == -2:
                return (MISSING_PASS, steps, cur, time_s,
                        deposited_j, lost_j, max_c, 0.0, -1, 0.0, b)  # fmt: skip
            if pass_n[b] < 0 or tr < 0 or not (radiation or tr < fast_from_s):
                return (PYTHON, steps, cur, time_s,
                        deposited_j, lost_j, max_c, 0.0, -1, 0.0, -1)  # fmt: skip
            whole, n_rem, r_rem, decay_rem, rad_rem = _wait_steps(tr, dt_max, r0, beta, kappa)
            coef = pass_coef[b]
            n = pass_n[b]
            p0, e0 = pass_at[b, 0], pass_at[b, 1]
            c_loss, c_max, dep, loss, l_max, top = run_pass(
                cur, dst, scratch, none, wx, wy, watch, masked, no_masks, no_extra, ta,
                whole, r_full, decay_full, rad_full, n_rem, r_rem, decay_rem, rad_rem,
                n, coef[0], coef[1], coef[2], ptrs[p0 : p0 + n + 1], indexes[e0:],
                weights[e0:], coef[3], t_upper,
            )  # fmt: skip
            if c_max > top:
                top = c_max
            if tr == 0 and max_c > top:  # ThermalModel.scan: the start's maximum counts
                top = max_c
            if top <= t_upper:
                chosen = j
                break
        if chosen < 0:
            return (WAIT, steps, cur, time_s, deposited_j,
                    lost_j, max_c, 0.0, -1, 0.0, -1)  # fmt: skip
        q = offered[chosen]
        b = pids[q]
        # as ThermalModel._travel_pass and _Timeline.run, summed in the same order
        time_s = time_s + tr + pass_coef[b][4]
        duration = pass_coef[b][5]
        deposited_j = deposited_j + 0.0 + dep * capacity
        lost_j = lost_j + c_loss * capacity + loss * capacity
        start = clock + tr
        if left[q] == 1:
            return (LAST, steps, dst, time_s, deposited_j,
                    lost_j, l_max, top, chosen, tr, -1)  # fmt: skip
        clock = start + duration
        max_c = l_max
        left[q] -= 1
        after_last = lanes[q] | ident_mask
        last = q
        here = b
        row = out[steps]
        row[0] = chosen
        row[1] = tr
        row[2] = start
        row[3] = duration
        row[4] = l_max
        row[5] = top
        steps += 1
        flip = 1 - flip
        cur = dst
        dst = other if flip else spare
