"""Numba kernels of the thermal model, each with the plain numpy reference it is tested against.

Layout shared by every kernel (all arrays C-contiguous):

- ``field`` (ny + 2, nx + 2): temperatures (°C) of the cells with a one-cell halo; cell
  (i, j) is ``field[i + 1, j + 1]``. The halo stays at 0 and is never read with a non-zero
  weight, which keeps the stencil loop free of branches.
- ``wx`` (ny, nx + 1): conductance factor of the link between cells (i, j - 1) and (i, j),
  1 for intact sheet, 0 across a cut, a void cell or the grid edge (columns 0 and nx are 0).
- ``wy`` (ny + 1, nx): the same between cells (i - 1, j) and (i, j) (rows 0 and ny are 0).
- ``watch`` (ny + 2, nx + 2): 0 on the cells whose maximum the kernels report, -inf on the
  others and on the halo: the maximum is taken over ``T + watch`` (the part mask of
  :mod:`thermal_mask`; all 0 inside for the whole sheet, which gives the plain maximum).
  While it watches every cell (``masked`` false) the stencil's own maximum is used, so the
  mask costs nothing until a cut isolates scrap; then :func:`masked_max` adds a tenth.

Void cells (outside the sheet) have all their links at 0 and start at ambient, so the
explicit step leaves them at ambient without a mask.

Explicit step, with ``r = α·dt/Δx²`` and the convection decay ``e = exp(-2h·dt/(ρ c δ))``::

    T' = Ta + e·(T - Ta + r·Σ_links w·(T_nb - T)) - ρ_rad·((T + 273.15)⁴ - (Ta + 273.15)⁴)

Every coefficient of the old temperatures is non-negative when ``4·r ≤ 1`` (and the radiation
derivative is bounded, see :mod:`thermal`), so the step is order-preserving: a cooler field
stays cooler everywhere after the step. Conduction alone conserves the sum of temperatures
exactly (every link adds to one cell what it takes from the other), so the loss of a step is
exactly the convection (and radiation) term.
"""

from __future__ import annotations

import math

import numba
import numpy as np

KELVIN = 273.15
#: the laser footprint is a Gaussian truncated at this many standard deviations
FOOTPRINT_SIGMAS = 4.0


#: reassociation and contraction let the stencil vectorise; no "no-NaN/no-inf" assumptions
FAST = {"reassoc", "contract", "arcp", "nsz"}


# --- explicit diffusion step ------------------------------------------------------------------
@numba.njit(cache=True, fastmath=FAST)
def diffuse_step(src, dst, wx, wy, ta, r, decay, rad, colmax):  # noqa: ANN001, ANN201
    """One explicit step from ``src`` into ``dst`` (padded fields).

    The scalars come in the field's dtype so that a float32 field is stepped in float32;
    ``colmax`` (nx) is scratch for a per-column running maximum, which vectorises where a
    scalar maximum would not. Returns ``(loss, max_dst)``: the sum over cells of the
    temperature lost to the surroundings (K·cells) and the maximum after the step.
    """
    ny = src.shape[0] - 2
    nx = src.shape[1] - 2
    loss = 0.0
    one = decay / decay
    omd = one - decay
    tak4 = (ta + KELVIN) ** 4
    for j in range(nx):
        colmax[j] = -np.inf
    # two copies of the loop so that the common one (no radiation) vectorises
    if rad > 0.0:
        for i in range(ny):
            for j in range(nx):
                t = src[i + 1, j + 1]
                flux = (
                    wx[i, j] * (src[i + 1, j] - t)
                    + wx[i, j + 1] * (src[i + 1, j + 2] - t)
                    + wy[i, j] * (src[i, j + 1] - t)
                    + wy[i + 1, j] * (src[i + 2, j + 1] - t)
                )
                u = t - ta + r * flux
                q = rad * ((t + KELVIN) ** 4 - tak4)
                v = ta + decay * u - q
                dst[i + 1, j + 1] = v
                loss += omd * u + q
                colmax[j] = max(colmax[j], v)
    else:
        for i in range(ny):
            for j in range(nx):
                t = src[i + 1, j + 1]
                flux = (
                    wx[i, j] * (src[i + 1, j] - t)
                    + wx[i, j + 1] * (src[i + 1, j + 2] - t)
                    + wy[i, j] * (src[i, j + 1] - t)
                    + wy[i + 1, j] * (src[i + 2, j + 1] - t)
                )
                u = t - ta + r * flux
                v = ta + decay * u
                dst[i + 1, j + 1] = v
                loss += omd * u
                colmax[j] = max(colmax[j], v)
    max_dst = -np.inf
    for j in range(nx):
        max_dst = max(max_dst, colmax[j])
    return loss, max_dst


def diffuse_step_ref(src, wx, wy, ta, r, decay, rad, watch=None):  # noqa: ANN001, ANN201
    """Numpy reference of :func:`diffuse_step`; returns ``(dst, loss, max_dst)`` (the maximum
    over the cells where the bool (ny, nx) ``watch`` is true, default all)."""
    t = src[1:-1, 1:-1]
    flux = (
        wx[:, :-1] * (src[1:-1, :-2] - t)
        + wx[:, 1:] * (src[1:-1, 2:] - t)
        + wy[:-1, :] * (src[:-2, 1:-1] - t)
        + wy[1:, :] * (src[2:, 1:-1] - t)
    )
    u = t - ta + r * flux
    v = ta + decay * u
    lost = (1.0 - decay) * u
    if rad > 0.0:
        q = rad * ((t + KELVIN) ** 4 - (ta + KELVIN) ** 4)
        v = v - q
        lost = lost + q
    dst = np.zeros_like(src)
    dst[1:-1, 1:-1] = v
    seen = v if watch is None else v[watch]
    return dst, float(lost.sum()), float(seen.max()) if seen.size else -math.inf


# --- laser deposit ----------------------------------------------------------------------------
@numba.njit(cache=True)
def _phi(z):  # noqa: ANN001, ANN202
    return 0.5 * (1.0 + math.erf(z * 0.7071067811865476))


@numba.njit(cache=True)
def deposit_pattern(sheet, ox, oy, cell, sigma, ax, ay, bx, by, nsteps, spacing):  # noqa: ANN001, ANN201
    """Where the heat of each step of a pass a→b goes: the deposit as a sparse pattern.

    The piece of path of each of the ``nsteps`` steps is sampled at the midpoints of equal
    pieces no longer than ``spacing``; each sample spreads its share over the cells by the
    exact integral of the (truncated, renormalised) Gaussian of ``sigma`` over each cell, so
    the energy does not depend on the grid: whatever falls on sheet cells is kept, what falls
    on void cells or off the grid is lost.

    Returns ``(ptr, index, weight)``: the entries of step ``k`` are ``ptr[k]:ptr[k + 1]``,
    ``index`` flat into the padded field, ``weight`` the fraction of the step's energy.
    A planner scans the same segment many times, so the pattern is computed once and reused.
    """
    ny, nx = sheet.shape
    step_len = math.hypot(bx - ax, by - ay) / nsteps
    ns = max(1, int(math.ceil(step_len / spacing)))
    reach = FOOTPRINT_SIGMAS * sigma
    width = int(math.ceil(2.0 * reach / cell)) + 2
    fx = np.empty(width)
    fy = np.empty(width)
    cap = nsteps * ns * width * width
    index = np.empty(cap, dtype=np.int64)
    weight = np.empty(cap)
    ptr = np.zeros(nsteps + 1, dtype=np.int64)
    n = 0
    share = 1.0 / ns
    for k in range(nsteps):
        for q in range(ns):
            s = (k + (q + 0.5) / ns) / nsteps
            px = ax + s * (bx - ax)
            py = ay + s * (by - ay)
            j0 = int(math.floor((px - reach - ox) / cell))
            j1 = int(math.floor((px + reach - ox) / cell))
            i0 = int(math.floor((py - reach - oy) / cell))
            i1 = int(math.floor((py + reach - oy) / cell))
            lo = _phi((ox + j0 * cell - px) / sigma)
            norm_x = _phi((ox + (j1 + 1) * cell - px) / sigma) - lo
            for j in range(j0, j1 + 1):
                hi = _phi((ox + (j + 1) * cell - px) / sigma)
                fx[j - j0] = (hi - lo) / norm_x
                lo = hi
            lo = _phi((oy + i0 * cell - py) / sigma)
            norm_y = _phi((oy + (i1 + 1) * cell - py) / sigma) - lo
            for i in range(i0, i1 + 1):
                hi = _phi((oy + (i + 1) * cell - py) / sigma)
                fy[i - i0] = (hi - lo) / norm_y
                lo = hi
            for i in range(max(i0, 0), min(i1, ny - 1) + 1):
                for j in range(max(j0, 0), min(j1, nx - 1) + 1):
                    if sheet[i, j]:
                        index[n] = (i + 1) * (nx + 2) + (j + 1)
                        weight[n] = share * fy[i - i0] * fx[j - j0]
                        n += 1
        ptr[k + 1] = n
    return ptr, index[:n].copy(), weight[:n].copy()


def deposit_segment_ref(field, sheet, ox, oy, cell, sigma, ax, ay, bx, by, amount, n):  # noqa: ANN001, ANN201
    """Numpy reference of one step of :func:`deposit_pattern`: ``amount`` K·cells along
    a→b sampled at ``n`` midpoints, each with a dense footprint. Returns
    ``(field, deposited)``."""
    from scipy.special import ndtr

    ny, nx = sheet.shape
    s = (np.arange(n) + 0.5) / n
    xs_edges = ox + cell * np.arange(nx + 1)
    ys_edges = oy + cell * np.arange(ny + 1)
    reach = FOOTPRINT_SIGMAS * sigma
    total = np.zeros((ny, nx))
    for px, py in zip(ax + s * (bx - ax), ay + s * (by - ay), strict=True):
        # window of cells the truncated footprint covers, including cells off the grid
        j0 = math.floor((px - reach - ox) / cell)
        j1 = math.floor((px + reach - ox) / cell)
        i0 = math.floor((py - reach - oy) / cell)
        i1 = math.floor((py + reach - oy) / cell)
        norm_x = ndtr((ox + (j1 + 1) * cell - px) / sigma) - ndtr((ox + j0 * cell - px) / sigma)
        norm_y = ndtr((oy + (i1 + 1) * cell - py) / sigma) - ndtr((oy + i0 * cell - py) / sigma)
        cx = np.diff(ndtr((xs_edges - px) / sigma)) / norm_x
        cy = np.diff(ndtr((ys_edges - py) / sigma)) / norm_y
        cols = np.arange(nx)
        rows = np.arange(ny)
        cx = np.where((cols >= j0) & (cols <= j1), cx, 0.0)
        cy = np.where((rows >= i0) & (rows <= i1), cy, 0.0)
        total += (amount / n) * np.outer(cy, cx)
    total = np.where(sheet, total, 0.0)
    out = field.copy()
    out[1:-1, 1:-1] += total
    return out, float(total.sum())


@numba.njit(cache=True)
def _zero_halo(field):  # noqa: ANN001, ANN202
    field[0, :] = 0
    field[-1, :] = 0
    field[:, 0] = 0
    field[:, -1] = 0


@numba.njit(cache=True, fastmath=FAST)
def masked_max(field, watch):  # noqa: ANN001, ANN201
    """The maximum of ``field + watch`` over the cells (both padded): the maximum over the
    cells ``watch`` marks with 0, -inf when it marks none. Per-column running maxima, as in
    :func:`diffuse_step`, so that it vectorises."""
    nx = field.shape[1] - 2
    colmax = np.full(nx, -np.inf)
    for i in range(1, field.shape[0] - 1):
        for j in range(nx):
            colmax[j] = max(colmax[j], field[i, j + 1] + watch[i, j + 1])
    m = -np.inf
    for j in range(nx):
        m = max(m, colmax[j])
    return m


# --- a whole pass -----------------------------------------------------------------------------
@numba.njit(cache=True)
def run_pass(
    src, out, scratch, step_max, wx, wy, watch, masked, extra, step_extra, ta,
    n_full, r_full, decay_full, rad_full,
    n_rem, r_rem, decay_rem, rad_rem,
    n, r, decay, rad, ptr, index, weight, amount_per_step, stop_above=np.inf,
):  # fmt: skip  # noqa: ANN001, ANN201
    """A wait (``n_full`` explicit steps of one length, then ``n_rem`` of another: whole
    steps and the remainder), then ``n`` steps each followed by the deposit of
    ``amount_per_step`` K·cells along the pattern of :func:`deposit_pattern`
    (``amount_per_step`` 0: pure cooling). One call for the travel before a pass and the pass
    saves the planner a round trip to Python; any of the three counts may be 0.

    The steps alternate between ``scratch`` and ``out`` so that the last one lands in ``out``:
    the caller allocates only the result, and ``scratch`` (any contents, zero halo) is reused
    from call to call. ``out``'s halo is zeroed here; ``src`` is left untouched.
    ``step_max`` receives the maximum over the watched cells after each of the
    ``n_full + n_rem + n`` steps, or nothing when it is empty (a planner needs only the peak);
    ``step_extra`` (steps, m) the maxima over the ``m`` further masks ``extra`` (m, ny + 2,
    nx + 2, in ``watch``'s form), when it has rows (a replay's scrap maxima). Maxima are
    over the watched cells throughout (``masked``: ``watch`` leaves some sheet out).
    Returns ``(cool_loss,
    cool_max, deposited, loss, last_max, peak)``: the heat lost during the wait and the
    maximum at its end (-inf without a wait), the energy bookkeeping of the pass steps
    (K·cells), the maximum after the last step and the largest maximum over the pass steps.

    A pass step whose maximum exceeds ``stop_above`` ends the call there, with that maximum
    as ``peak`` and ``out`` unfinished: a planner's try that breaks ``T_u`` is dropped
    whatever the rest of the pass does (at 200² its first step above ``T_u`` comes at
    about half the pass).
    """
    n_cool = n_full + n_rem
    total = n_cool + n
    _zero_halo(out)
    colmax = np.empty(src.shape[1] - 2, dtype=src.dtype)
    record = len(step_max) > 0
    cool_loss = 0.0
    cool_max = -np.inf
    deposited = 0.0
    loss = 0.0
    peak = -np.inf
    m_dst = -np.inf
    cur = src
    for s in range(total):
        dst = out if (total - 1 - s) % 2 == 0 else scratch
        if s < n_full:
            lost, m_dst = diffuse_step(cur, dst, wx, wy, ta, r_full, decay_full, rad_full, colmax)
            if masked:
                m_dst = masked_max(dst, watch)
            cool_loss += lost
            cool_max = m_dst
        elif s < n_cool:
            lost, m_dst = diffuse_step(cur, dst, wx, wy, ta, r_rem, decay_rem, rad_rem, colmax)
            if masked:
                m_dst = masked_max(dst, watch)
            cool_loss += lost
            cool_max = m_dst
        else:
            k = s - n_cool
            lost, m_dst = diffuse_step(cur, dst, wx, wy, ta, r, decay, rad, colmax)
            if masked:
                m_dst = masked_max(dst, watch)
            loss += lost
            if amount_per_step > 0.0:
                flat = dst.ravel()
                seen = watch.ravel()
                for e in range(ptr[k], ptr[k + 1]):
                    q = amount_per_step * weight[e]
                    v = flat[index[e]] + q
                    flat[index[e]] = v
                    deposited += q
                    m_dst = max(m_dst, v + seen[index[e]])
            peak = max(peak, m_dst)
            if m_dst > stop_above:
                return cool_loss, cool_max, deposited, loss, m_dst, peak
        if record:
            step_max[s] = m_dst
        for e in range(step_extra.shape[1]):
            step_extra[s, e] = masked_max(dst, extra[e])
        cur = dst
    return cool_loss, cool_max, deposited, loss, m_dst, peak


def run_pass_ref(
    src, sheet, wx, wy, ta, waits, r, decay, rad, nsteps, ax, ay, bx, by,
    amount_per_step, ox, oy, cell, sigma, spacing, watch=None,
):  # fmt: skip  # noqa: ANN001, ANN201
    """Numpy reference of :func:`run_pass` with its pattern: the wait's reference steps
    (``waits``: (count, (r, decay, rad)) for the whole steps and the remainder), then
    reference steps with the deposit of each step's piece of path by the dense reference
    footprint; maxima over the bool (ny, nx) ``watch`` (default all cells).
    Returns ``(field, step_max, cool_loss, deposited, loss, peak)``."""
    seen = np.ones(sheet.shape, dtype=bool) if watch is None else watch
    cur = src
    maxima = []
    cool_loss = deposited = loss = 0.0
    for count, coef in waits:
        for _ in range(count):
            cur, lost, m = diffuse_step_ref(cur, wx, wy, ta, *coef, watch=seen)
            cool_loss += lost
            maxima.append(m)
    ns = max(1, math.ceil(math.hypot(bx - ax, by - ay) / nsteps / spacing))
    for k in range(nsteps):
        cur, lost, _ = diffuse_step_ref(cur, wx, wy, ta, r, decay, rad)
        loss += lost
        if amount_per_step > 0.0:
            s0, s1 = k / nsteps, (k + 1) / nsteps
            cur, d = deposit_segment_ref(
                cur, sheet, ox, oy, cell, sigma,
                ax + s0 * (bx - ax), ay + s0 * (by - ay),
                ax + s1 * (bx - ax), ay + s1 * (by - ay),
                amount_per_step, ns,
            )  # fmt: skip
            deposited += d
        inner = cur[1:-1, 1:-1][seen]
        maxima.append(float(inner.max()) if inner.size else -math.inf)
    step_max = np.array(maxima)
    peak = float(step_max[len(step_max) - nsteps :].max())
    return cur, step_max, cool_loss, deposited, loss, peak


# --- connected pieces -------------------------------------------------------------------------
@numba.njit(cache=True)
def label_pieces(wx, wy, sheet):  # noqa: ANN001, ANN201
    """The connected pieces of sheet through the links that conduct (``w > 0``): labels
    (ny, nx) numbered 0, 1, … in the order of their first cell (row-major), -1 on void.
    Returns ``(count, labels)``. A flood fill with an explicit stack: linear in the cells,
    where building a sparse graph for ``scipy.sparse.csgraph`` (the reference,
    :func:`thermal_mask.pieces`) costs twenty times more at 200²."""
    ny, nx = sheet.shape
    labels = np.full((ny, nx), -1, dtype=np.int64)
    stack = np.empty(ny * nx, dtype=np.int64)
    count = 0
    for i0 in range(ny):
        for j0 in range(nx):
            if not sheet[i0, j0] or labels[i0, j0] >= 0:
                continue
            labels[i0, j0] = count
            top = 0
            stack[top] = i0 * nx + j0
            top += 1
            while top > 0:
                top -= 1
                c = stack[top]
                i = c // nx
                j = c - i * nx
                if wx[i, j] > 0 and labels[i, j - 1] < 0:
                    labels[i, j - 1] = count
                    stack[top] = c - 1
                    top += 1
                if wx[i, j + 1] > 0 and labels[i, j + 1] < 0:
                    labels[i, j + 1] = count
                    stack[top] = c + 1
                    top += 1
                if wy[i, j] > 0 and labels[i - 1, j] < 0:
                    labels[i - 1, j] = count
                    stack[top] = c - nx
                    top += 1
                if wy[i + 1, j] > 0 and labels[i + 1, j] < 0:
                    labels[i + 1, j] = count
                    stack[top] = c + nx
                    top += 1
            count += 1
    return count, labels


@numba.njit(cache=True)
def part_watch(wx, wy, sheet, faces, watch):  # noqa: ANN001, ANN201
    """The part mask of :func:`thermal_mask.part_mask` written into ``watch`` (padded, in its
    dtype: 0 on the part, -inf elsewhere and on the halo), by one flood fill from the face
    cells through the conducting links; every sheet cell is part when there is no face cell.
    Returns whether some sheet is not part (``Links.masked``). One call where the numpy
    version took five (~20 µs on the planner's 25-cell proxy, once per new cut pattern)."""
    ny, nx = sheet.shape
    part = np.zeros((ny, nx), dtype=np.bool_)
    stack = np.empty(ny * nx, dtype=np.int64)
    top = 0
    seeded = False
    for i in range(ny):
        for j in range(nx):
            if faces[i, j]:
                seeded = True
                if sheet[i, j] and not part[i, j]:
                    part[i, j] = True
                    stack[top] = i * nx + j
                    top += 1
    if not seeded:
        part[:, :] = sheet
    while top > 0:
        top -= 1
        c = stack[top]
        i = c // nx
        j = c - i * nx
        if wx[i, j] > 0 and not part[i, j - 1]:
            part[i, j - 1] = True
            stack[top] = c - 1
            top += 1
        if wx[i, j + 1] > 0 and not part[i, j + 1]:
            part[i, j + 1] = True
            stack[top] = c + 1
            top += 1
        if wy[i, j] > 0 and not part[i - 1, j]:
            part[i - 1, j] = True
            stack[top] = c - nx
            top += 1
        if wy[i + 1, j] > 0 and not part[i + 1, j]:
            part[i + 1, j] = True
            stack[top] = c + nx
            top += 1
    watch[:, :] = -np.inf
    masked = False
    for i in range(ny):
        for j in range(nx):
            if part[i, j]:
                watch[i + 1, j + 1] = 0.0
            elif sheet[i, j]:
                masked = True
    return masked


def label_pieces_ref(wx, wy, sheet):  # noqa: ANN001, ANN201
    """Reference of :func:`label_pieces` by ``scipy.sparse.csgraph`` (labels in its own
    numbering): ``(count, labels)``."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    ny, nx = sheet.shape
    idx = np.arange(ny * nx).reshape(ny, nx)
    hx = wx[:, 1:-1] > 0
    vy = wy[1:-1, :] > 0
    p = np.concatenate([idx[:, :-1][hx], idx[:-1, :][vy]])
    q = np.concatenate([idx[:, 1:][hx], idx[1:, :][vy]])
    graph = sp.coo_matrix((np.ones(len(p), dtype=np.int8), (p, q)), shape=(ny * nx, ny * nx))
    _, labels = connected_components(graph, directed=False)
    labels = np.where(sheet, labels.reshape(ny, nx), -1)
    return len(np.unique(labels[sheet])), labels
