"""Compiled kernels for the hot loops, each with the numpy code it replaces kept as the reference.

Two loops dominate a step: the closed-loop rates of every agent at every RK4 stage (about 150
numpy calls per stage, which at N = 100 cost far more than the arithmetic), and the exact
nearest-agent search behind the Lloyd coverage cost. Here each is one pass in numba over the
agents (and samples), written in the same operation order as its numpy twin, so the two agree to
rounding (the tests hold them equal to 1e-12).

The backend is chosen once per process, from the environment variable ``SWARM_COVER_KERNELS``
(``numba``, ``numpy``, or ``auto``, the default: numba when it imports); :func:`use_backend`
switches it in a ``with`` block (the tests run both paths through it). Without numba
everything runs on the numpy paths, with identical results to rounding.

Compiled functions are cached on disk (numba's ``cache=True``), so a process pays the
compilation (a few seconds) only once per machine and numba version.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

__all__ = [
    "BACKENDS",
    "actions_for_kernel",
    "backend",
    "ball_contains_kernel",
    "closed_loop_kernel",
    "command_kernel",
    "lloyd_search_kernel",
    "local_rewards_kernel",
    "mix_links_kernel",
    "nearest_two_kernel",
    "numba_available",
    "poisson_accept_kernel",
    "rk4_stage_kernel",
    "sample_tiles",
    "sincos",
    "sincos_kernel",
    "use_backend",
]

BACKENDS = ("auto", "numba", "numpy")
ENV_VAR = "SWARM_COVER_KERNELS"

try:  # numba is a normal dependency; the numpy paths keep the package usable without it
    import numba

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None
    _HAVE_NUMBA = False


def numba_available() -> bool:
    """Whether numba imports in this process."""
    return _HAVE_NUMBA


def _resolve(name: str) -> str:
    if name not in BACKENDS:
        raise ValueError(f"{ENV_VAR} must be one of {', '.join(BACKENDS)}, got {name!r}")
    if name == "auto":
        return "numba" if _HAVE_NUMBA else "numpy"
    if name == "numba" and not _HAVE_NUMBA:
        raise ValueError(f"{ENV_VAR}=numba but numba does not import; pip install numba")
    return name


_backend = _resolve(os.environ.get(ENV_VAR, "auto").strip().lower() or "auto")


def backend() -> str:
    """The active backend, ``"numba"`` or ``"numpy"``."""
    return _backend


@contextmanager
def use_backend(name: str) -> Iterator[str]:
    """Run a block with the kernels of ``name`` (``auto``, ``numba`` or ``numpy``).

    Raises
    ------
    ValueError
        If ``name`` is not a backend, or is ``numba`` where numba does not import.
    """
    global _backend
    previous, _backend = _backend, _resolve(name)
    try:
        yield _backend
    finally:
        _backend = previous


def _jit(func: Any) -> Any:
    if not _HAVE_NUMBA:
        return None
    return numba.njit(cache=True, nogil=True, error_model="numpy")(func)


def _jit_noalias(func: Any) -> Any:
    # As _jit, and the array arguments marked noalias for LLVM (numba's compiler has the flag
    # but no jit option for it; the hook below is its per-dispatcher flags customization).
    # LLVM then vectorizes loops that read many input rows and write many output rows, which
    # it otherwise gives up on for want of run-time overlap checks. The caller must pass
    # outputs that share no memory with the inputs. Without the hook (another numba), the
    # kernel compiles as _jit's: the same values, slower.
    dispatcher = _jit(func)
    compiler = getattr(dispatcher, "_compiler", None)
    if compiler is not None and callable(getattr(compiler, "_customize_flags", None)):

        def customize(flags: Any) -> Any:
            flags.noalias = True
            return flags

        compiler._customize_flags = customize
    return dispatcher


# Sine and cosine --------------------------------------------------------------------------------
# fdlibm's reduction by pi/2 (Cody-Waite: pi/2 in three parts of 33 bits, so k * part is exact
# for |k| < 2**20, then the rest of pi/2 for angles close to a multiple of it) and its kernel
# polynomials on [-pi/4, pi/4], both < 1 ulp. Written without a library call, the loop over
# agents vectorizes (about ten times libm's scalar sin and cos on AVX-512), and the result is
# the same on every x86-64 CPU (no FMA contraction without fastmath). Beyond
# TRIG_REDUCTION_LIMIT the reduction loses bits; those angles go to libm.
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32  # pi/2 - (the three parts): keeps r exact near k pi/2
_INV_PIO2 = 6.36619772367581382433e-01
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
# rad; up to here the polynomial path stayed within 1 ulp of the correctly rounded value in
# every sample (from about 4e3 rad, without the reduction's tail, it reaches 2 ulp)
TRIG_REDUCTION_LIMIT = 2048.0


def _quadrant(angle: Any) -> Any:
    # the nearest multiple k of pi/2 (float); plain arithmetic, so the same code serves a
    # scalar in numba and an array in numpy
    return np.floor(angle * _INV_PIO2 + 0.5)


def _reduced(angle: Any, quadrant: Any) -> Any:
    # angle - k pi/2, in [-pi/4, pi/4]
    return (((angle - quadrant * _PIO2_1) - quadrant * _PIO2_2) - quadrant * _PIO2_3) - (
        quadrant * _PIO2_3T
    )


def _polynomials(r: Any) -> tuple[Any, Any]:
    # sine and cosine of r in [-pi/4, pi/4]
    z = r * r
    sin_tail = _S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))
    sine = r + (z * r) * (_S1 + z * sin_tail)
    cos_tail = z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
    half = 0.5 * z
    w = 1.0 - half
    return sine, w + (((1.0 - w) - half) + z * cos_tail)


_quadrant_numpy, _reduced_numpy = _quadrant, _reduced
# the two Horner chains side by side, highest coefficient first: sine S6..S1, cosine C6..C1
_HORNER = np.array([[_S6, _S5, _S4, _S3, _S2, _S1], [_C6, _C5, _C4, _C3, _C2, _C1]])


def _polynomials_numpy(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # _polynomials on an array, both chains in one (2, ...) array: each step is the scalar
    # code's ``coefficient + z * p``, so the bits are the same, in half the numpy calls
    z = r * r
    column = (slice(None), 0, *([None] * z.ndim))  # coefficient k of both chains, (2, 1, ...)
    p = np.broadcast_to(_HORNER[column], (2, *z.shape))
    for k in range(1, 5):
        p = _HORNER[(slice(None), k, *column[2:])] + z * p
    sine = r + (z * r) * (_S1 + z * p[0])
    half = 0.5 * z
    w = 1.0 - half
    cos_tail = z * (_C1 + z * p[1])
    return sine, w + (((1.0 - w) - half) + z * cos_tail)


def _sincos(angle: float) -> tuple[float, float]:
    quadrant = _quadrant(angle)
    sine, cosine = _polynomials(_reduced(angle, quadrant))
    q = np.int64(quadrant) & 3
    if q & 1:
        sine, cosine = cosine, -sine
    if q & 2:
        sine, cosine = -sine, -cosine
    return sine, cosine


def sincos(angles: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Sine and cosine of ``angles`` (rad, any shape), elementwise, in numpy.

    The same operations as the compiled kernels' trigonometry (fdlibm's reduction by pi/2 and
    its polynomials, libm beyond :data:`TRIG_REDUCTION_LIMIT` and for inf and nan), so both
    backends give the same bits: within 1 ulp of the correctly rounded values (sampled), so
    within 2 of ``np.sin`` and ``np.cos``. Every attitude angle of the 14-state model
    (docs/model.md) goes through it: the dynamics, the tracking law, the observation.

    Returns
    -------
    sines, cosines
        Float64 arrays of the shape of ``angles``.
    """
    a = np.asarray(angles, dtype=np.float64)
    in_range = np.abs(a) <= TRIG_REDUCTION_LIMIT
    every = bool(in_range.all())
    x = a if every else np.where(in_range, a, 0.0)
    quadrant = _quadrant_numpy(x)
    if not quadrant.any():
        # every angle within pi/4 (the usual attitude): k = 0 reduces each to itself exactly
        sine, cosine = _polynomials_numpy(x)
    else:
        sine, cosine = _polynomials_numpy(_reduced_numpy(x, quadrant))
        q = quadrant.astype(np.int64) & 3
        odd = (q & 1).astype(bool)
        sine, cosine = np.where(odd, cosine, sine), np.where(odd, -sine, cosine)
        flip = (q & 2).astype(bool)
        sine, cosine = np.where(flip, -sine, sine), np.where(flip, -cosine, cosine)
    if not every:
        sine = np.where(in_range, sine, np.sin(a))
        cosine = np.where(in_range, cosine, np.cos(a))
    return sine, cosine


def _sincos_rows(angles: np.ndarray, sines: np.ndarray, cosines: np.ndarray) -> None:
    # angles (m, K) -> sines, cosines (m, K); one vectorizable pass, then libm for the rare
    # angle beyond the reduction's range (and for inf and nan, which libm maps to nan)
    m, n = angles.shape
    for j in range(m):
        for i in range(n):
            sines[j, i], cosines[j, i] = _sincos(angles[j, i])
    for j in range(m):
        for i in range(n):
            a = angles[j, i]
            if not abs(a) <= TRIG_REDUCTION_LIMIT:
                sines[j, i], cosines[j, i] = np.sin(a), np.cos(a)


if _HAVE_NUMBA:
    _quadrant = numba.njit(cache=True, inline="always")(_quadrant)
    _reduced = numba.njit(cache=True, inline="always")(_reduced)
    _polynomials = numba.njit(cache=True, inline="always")(_polynomials)
    _sincos = numba.njit(cache=True, inline="always")(_sincos)
    _sincos_rows = numba.njit(cache=True, nogil=True, error_model="numpy")(_sincos_rows)


def sincos_kernel() -> Any:
    """The compiled sine and cosine of ``angles (m, K)`` into ``sines, cosines (m, K)``.

    fdlibm's argument reduction and polynomials (< 1 ulp from the correctly rounded value up
    to :data:`TRIG_REDUCTION_LIMIT` rad, libm beyond), in a loop that vectorizes; the closed
    loop and the observation kernel use it for the attitude angles. None on the numpy
    backend (:func:`sincos` computes the same values in numpy).
    """
    return _sincos_rows if _backend == "numba" else None


# Closed-loop rates ------------------------------------------------------------------------------
def _closed_loop_rates(
    x: np.ndarray,
    desired: np.ndarray,
    k1: float,
    k2: float,
    k3: float,
    k4: float,
    k5: float,
    k6: float,
    g: float,
    scale: float,
    eps: float,
    limits: np.ndarray,
    out: np.ndarray,
    bad: np.ndarray,
    saturated: np.ndarray,
) -> None:
    # Mirrors control.closed_loop_rates term by term (same grouping of every product and sum)
    # so that both give the same rates to rounding; see that function for the derivation.
    n = x.shape[1]
    sines, cosines = np.empty((3, n)), np.empty((3, n))
    _sincos_rows(x[6:9], sines, cosines)
    for i in range(n):
        sphi, stheta, spsi = sines[0, i], sines[1, i], sines[2, i]
        cphi, ctheta, cpsi = cosines[0, i], cosines[1, i], cosines[2, i]
        phid, thetad, psid = x[9, i], x[10, i], x[11, i]
        p = x[12, i] * scale if scale != 1.0 else x[12, i]
        pd = x[13, i] * scale if scale != 1.0 else x[13, i]
        bx, by, bz = stheta * cphi, -sphi, ctheta * cphi
        wx, wz = ctheta * phid, psid - stheta * phid
        cx = thetad * bz - wz * by
        cy = wz * bx - wx * bz
        cz = wx * by - thetad * bx
        e0 = (desired[0, i] - x[0, i]) * k4 - k3 * x[3, i]
        e1 = (desired[1, i] - x[1, i]) * k4 - k3 * x[4, i]
        e2 = (desired[2, i] - x[2, i]) * k4 - k3 * x[5, i]
        ex = cpsi * e0 + spsi * e1
        ey = cpsi * e1 - spsi * e0
        alpha = k2 * p + k1 * pd
        gamma = k1 * p + 2.0 * pd
        u4 = -k5 * psid - k6 * x[8, i]
        ptd = phid * thetad
        qx = -stheta * ptd - thetad * psid
        qy = ctheta * phid * psid
        qz = -ctheta * ptd
        qzu = qz + u4
        hx = qy * bz - qzu * by + thetad * cz - wz * cy
        hy = qzu * bx - qx * bz + wz * cx - wx * cz
        hz = qx * by - qy * bx + wx * cy - thetad * cx
        c_x = ex - alpha * bx - gamma * cx - p * hx
        c_y = ey - alpha * by - gamma * cy - p * hy
        c_z = e2 + g * k2 - alpha * bz - gamma * cz - p * hz
        is_bad = (p <= eps) or (abs(cphi) <= eps)
        bad[i] = is_bad
        if is_bad:
            u1 = u2 = u3 = u4 = 0.0
        else:
            u1 = bx * c_x + by * c_y + bz * c_z
            if scale != 1.0:
                u1 /= scale
            u2 = -sphi * (stheta * c_x + ctheta * c_z)
            u2 -= cphi * c_y
            u2 /= p
            u3 = ctheta * c_x - stheta * c_z
            u3 /= p * cphi
        clipped = False
        lim = limits[0]
        if u1 > lim or u1 < -lim:
            u1 = min(max(u1, -lim), lim)
            clipped = True
        lim = limits[1]
        if u2 > lim or u2 < -lim:
            u2 = min(max(u2, -lim), lim)
            clipped = True
        if u3 > lim or u3 < -lim:
            u3 = min(max(u3, -lim), lim)
            clipped = True
        if u4 > lim or u4 < -lim:
            u4 = min(max(u4, -lim), lim)
            clipped = True
        saturated[i] = clipped
        out[0, i] = x[3, i]
        out[1, i] = x[4, i]
        out[2, i] = x[5, i]
        pbx, pby = p * bx, p * by
        out[3, i] = cpsi * pbx - spsi * pby
        out[4, i] = spsi * pbx + cpsi * pby
        out[5, i] = p * bz - g
        out[6, i] = x[9, i]
        out[7, i] = x[10, i]
        out[8, i] = x[11, i]
        out[9, i] = u2
        out[10, i] = u3
        out[11, i] = u4
        out[12, i] = x[13, i]
        out[13, i] = u1


# its loop over agents vectorizes only with the arrays known apart (3x at 6,400 agents)
_closed_loop_compiled = _jit_noalias(_closed_loop_rates)


def closed_loop_kernel() -> Any:
    """The compiled closed-loop rates, or None on the numpy backend.

    Signature ``(x (14, K), desired (3, K), k1..k6, g, thrust_scale, eps, limits (2,),
    out (14, K), bad (K,) bool, saturated (K,) bool) -> None``; ``limits`` holds the bounds on
    ``|u1|`` and on ``|u2|, |u3|, |u4|`` (inf for none). Used by
    :func:`swarm_cover_env.core.control.closed_loop_rates`. Compiled on the premise that
    ``out``, ``bad`` and ``saturated`` share no memory with ``x``, ``desired`` and ``limits``
    (LLVM's noalias): a caller must copy an input that overlaps an output.
    """
    return _closed_loop_compiled if _backend == "numba" else None


# The DNN transport's mixing -----------------------------------------------------------------------
def _mix_links(
    extended: np.ndarray, mentors: np.ndarray, weights: np.ndarray, out: np.ndarray
) -> None:
    # out[d, i] = sum_k weights[k, i] * extended[d, mentors[k, i]], the products and the sum
    # in the order of SwarmReference's gather, multiply and add
    dim = extended.shape[0]
    slots, n = mentors.shape
    for d in range(dim):
        for i in range(n):
            acc = extended[d, mentors[0, i]] * weights[0, i] + (
                extended[d, mentors[1, i]] * weights[1, i]
            )
            for k in range(2, slots):
                acc += extended[d, mentors[k, i]] * weights[k, i]
            out[d, i] = acc


_mix_links_compiled = _jit(_mix_links)


def mix_links_kernel() -> Any:
    """The compiled mixing of the DNN transport: the reference ``r_{i,d} = Σ_j w_ij r_j`` (eq. (2)).

    Signature ``(extended (n, M), mentors (n+1, K) int64, weights (n+1, K), out (>= n, K))``:
    ``out[d, i] = sum_k weights[k, i] * extended[d, mentors[k, i]]``, the same products and
    sums in the same order as :class:`~swarm_cover_env.core.sim.SwarmReference`'s numpy
    gather; None on the numpy backend.
    """
    return _mix_links_compiled if _backend == "numba" else None


# Runge-Kutta stages -------------------------------------------------------------------------------
def _rk4_stage(x: np.ndarray, rates: np.ndarray, h: float, out: np.ndarray) -> None:
    # out = rates * h + x in one pass: the simulator's np.multiply then += (same two roundings)
    m, n = x.shape
    for j in range(m):
        for i in range(n):
            out[j, i] = rates[j, i] * h + x[j, i]


def _rk4_finish(
    x: np.ndarray, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray, dt: float
) -> None:
    # x += (k1 + 2 (k2 + k3) + k4) dt / 6, grouped as the numpy twin groups it
    m, n = x.shape
    w = dt / 6.0
    for j in range(m):
        for i in range(n):
            x[j, i] += ((k1[j, i] + (k2[j, i] + k3[j, i]) * 2.0) + k4[j, i]) * w


_rk4_stage_compiled = _jit(_rk4_stage)
_rk4_finish_compiled = _jit(_rk4_finish)


def rk4_stage_kernel() -> Any:
    """The compiled RK4 stage point ``out = x + h k`` and update ``x += dt/6 (k1+2k2+2k3+k4)``.

    Returns ``(stage, finish)`` with signatures ``stage(x (m, K), rates (m, K), h, out (m, K))``
    and ``finish(x, k1, k2, k3, k4, dt)`` (in place on ``x``), or None on the numpy backend.
    Each is one pass over the state instead of two and six numpy calls, with the same
    roundings as the simulator's numpy code (which stays the reference).
    """
    if _backend != "numba":
        return None
    return _rk4_stage_compiled, _rk4_finish_compiled


# Nearest agents of each sample -------------------------------------------------------------------
TILE_SAMPLES = 64  # samples per tile of the nearest-agent search (measured fastest at N ~ 100)


def sample_tiles(
    points: np.ndarray, starts: np.ndarray, counts: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tiles of the samples for :func:`nearest_two_kernel`: nearby samples of one swarm.

    Each swarm's samples are binned on a grid whose cells hold about ``TILE_SAMPLES`` samples.

    Parameters
    ----------
    points
        ``(M, n)`` samples, swarm after swarm.
    starts, counts
        ``(B,)`` first row and number of rows of each swarm.

    Returns
    -------
    coords
        ``(3, M)`` the samples' coordinates in tile order (z = 0 for planar samples).
    tile_start
        ``(T + 1,)`` offsets into ``members``.
    members
        ``(M,)`` sample rows, tile after tile.
    lower, upper
        ``(T, 3)`` bounding box of each tile's samples (m; z = 0 for planar samples).
    swarm
        ``(T,)`` the swarm of each tile.
    """
    dim = points.shape[1]
    bounds, member_rows, lows, highs, swarms = [0], [], [], [], []
    for b, (first, count) in enumerate(zip(starts, counts, strict=True)):
        rows = np.arange(first, first + count)
        pts = points[rows]
        low, high = pts.min(axis=0), pts.max(axis=0)
        span = np.maximum(high - low, 1e-9)
        cells = max(1.0, count / TILE_SAMPLES)
        side = float(np.prod(span)) ** (1.0 / dim) / cells ** (1.0 / dim)
        shape = np.maximum(1, np.ceil(span / side)).astype(np.int64)
        cell = np.minimum(((pts - low) / side).astype(np.int64), shape - 1)
        key = np.ravel_multi_index(tuple(cell.T), tuple(shape))
        order = np.argsort(key, kind="stable")
        key, rows, pts = key[order], rows[order], pts[order]
        cuts = np.flatnonzero(np.diff(key)) + 1
        for part_rows, part in zip(np.split(rows, cuts), np.split(pts, cuts), strict=True):
            member_rows.append(part_rows)
            lows.append(part.min(axis=0))
            highs.append(part.max(axis=0))
            swarms.append(b)
            bounds.append(bounds[-1] + len(part_rows))
    members = np.concatenate(member_rows).astype(np.int64)
    coords = np.zeros((3, len(points)))  # planar samples get z = 0 (adding 0.0 is exact)
    coords[:dim] = points[members].T
    lower = np.zeros((len(swarms), 3))
    upper = np.zeros((len(swarms), 3))
    lower[:, :dim], upper[:, :dim] = lows, highs
    return (
        coords,
        np.array(bounds, dtype=np.int64),
        members,
        lower,
        upper,
        np.array(swarms, dtype=np.int64),
    )


def _box_bounds(
    low: float, high: float, a: float, lower: float, upper: float
) -> tuple[float, float]:
    below, above = low - a, a - high
    gap = below if below > above else above
    gap = gap if gap > 0.0 else 0.0
    below, above = abs(below), abs(above)
    reach = below if below > above else above
    return lower + gap * gap, upper + reach * reach


def _nearest_pass_2d(
    px: np.ndarray,
    py: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    candidates: np.ndarray,
    k: int,
    count: int,
    d1: np.ndarray,
    who: np.ndarray,
) -> None:
    # The nearest only, over the tile's samples, two candidates per pass: half the loads and
    # stores of d1 and who, and candidates still met in index order (strict <: the lower
    # index keeps a tie; an odd last candidate is paired with itself, which changes
    # nothing). Without z, whose terms are exactly 0.0 for planar missions.
    for r in range(0, k, 2):
        j, m = candidates[r], candidates[min(r + 1, k - 1)]
        jx, jy, mx, my = ax[j], ay[j], ax[m], ay[m]
        for q in range(count):
            dx, dy = px[q] - jx, py[q] - jy
            s = dx * dx + dy * dy
            ex, ey = px[q] - mx, py[q] - my
            u = ex * ex + ey * ey
            old, mate = d1[q], who[q]
            closer = s < old
            mate = j if closer else mate
            old = s if closer else old
            closer = u < old
            who[q] = m if closer else mate
            d1[q] = u if closer else old


def _nearest_pass(
    px: np.ndarray,
    py: np.ndarray,
    pz: np.ndarray,
    ax: np.ndarray,
    ay: np.ndarray,
    az: np.ndarray,
    candidates: np.ndarray,
    k: int,
    count: int,
    d1: np.ndarray,
    d2: np.ndarray,
    who: np.ndarray,
) -> None:
    # The nearest and second-nearest over the tile's samples, candidate after candidate in
    # index order (strict <: the lower index keeps a tie).
    for r in range(k):
        j = candidates[r]
        qx, qy, qz = ax[j], ay[j], az[j]
        for q in range(count):
            dx, dy, dz = px[q] - qx, py[q] - qy, pz[q] - qz
            s = dx * dx + dy * dy + dz * dz
            old = d1[q]
            closer = s < old
            above = s if s > old else old
            d2[q] = above if above < d2[q] else d2[q]
            who[q] = j if closer else who[q]
            d1[q] = s if closer else old


def _nearest_tiles(
    coords: np.ndarray,
    tile_start: np.ndarray,
    members: np.ndarray,
    tile_lower: np.ndarray,
    tile_upper: np.ndarray,
    tile_swarm: np.ndarray,
    agents: np.ndarray,
    alive: np.ndarray,
    need_second: bool,
    best_d2: np.ndarray,
    second_d2: np.ndarray,
    nearest: np.ndarray,
    tile_first: int,
    tile_stop: int,
) -> None:
    # Per tile, every live agent gets a lower and an upper bound on its distance to any sample
    # in the tile's box. No sample can have as nearest (second-nearest) an agent whose lower
    # bound exceeds the smallest (second-smallest) upper bound, so only the agents under it are
    # searched, in index order: exact, with the lowest index winning a tie. Planar missions
    # run with a zero third coordinate (adding 0.0 is exact) so that no loop runs over the
    # dimension; the candidate loop is outside the sample loop, whose element-wise selects
    # over a tile's contiguous samples vectorize.
    _, n_agents, dim = agents.shape
    ax, ay, az = np.empty(n_agents), np.empty(n_agents), np.zeros(n_agents)
    lower = np.empty(n_agents)
    upper = np.empty(n_agents)
    barrier = np.zeros(n_agents)  # 0 for live agents, inf for lost ones
    candidates = np.empty(n_agents, dtype=np.int64)
    size = 0
    for t in range(tile_first, tile_stop):
        size = max(size, tile_start[t + 1] - tile_start[t])
    d1 = np.empty(size)
    d2 = np.empty(size)
    who = np.empty(size, dtype=np.int64)
    current = -1
    for t in range(tile_first, tile_stop):
        b = tile_swarm[t]
        if b != current:
            current = b
            for j in range(n_agents):
                ax[j], ay[j] = agents[b, j, 0], agents[b, j, 1]
                if dim == 3:
                    az[j] = agents[b, j, 2]
                barrier[j] = 0.0 if alive[b, j] else np.inf
        lx, ly, lz = tile_lower[t, 0], tile_lower[t, 1], tile_lower[t, 2]
        hx, hy, hz = tile_upper[t, 0], tile_upper[t, 1], tile_upper[t, 2]
        # the bounds in a loop without a carried value (it vectorizes; planar missions skip
        # z, whose bounds add exactly 0.0), then the two smallest upper bounds
        if dim == 3:
            for j in range(n_agents):
                lo, hi = _box_bounds(lx, hx, ax[j], 0.0, 0.0)
                lo, hi = _box_bounds(ly, hy, ay[j], lo, hi)
                lo, hi = _box_bounds(lz, hz, az[j], lo, hi)
                lower[j] = lo
                upper[j] = hi + barrier[j]
        else:
            for j in range(n_agents):
                lo, hi = _box_bounds(lx, hx, ax[j], 0.0, 0.0)
                lo, hi = _box_bounds(ly, hy, ay[j], lo, hi)
                lower[j] = lo
                upper[j] = hi + barrier[j]
        u1, u2 = np.inf, np.inf
        for j in range(n_agents):
            value = upper[j]
            above = value if value > u1 else u1
            u2 = above if above < u2 else u2
            u1 = value if value < u1 else u1
        threshold = u2 if need_second else u1
        k = 0
        for j in range(n_agents):
            candidates[k] = j
            k += alive[b, j] & (lower[j] <= threshold)
        first, count = tile_start[t], tile_start[t + 1] - tile_start[t]
        px = coords[0, first : first + count]
        py = coords[1, first : first + count]
        pz = coords[2, first : first + count]
        d1[:count] = np.inf
        d2[:count] = np.inf
        who[:count] = -1
        if dim == 2 and not need_second:
            _nearest_pass_2d(px, py, ax, ay, candidates, k, count, d1, who)
        else:
            _nearest_pass(px, py, pz, ax, ay, az, candidates, k, count, d1, d2, who)
            if not need_second:
                d2[:count] = np.inf  # not searched
        for q in range(count):
            m = members[first + q]
            best_d2[m], second_d2[m], nearest[m] = d1[q], d2[q], who[q]


def _reduceat_sum(values: np.ndarray, start: int, count: int) -> float:
    # np.add.reduceat's sum of values[start : start + count], operation for operation: the
    # first value plus numpy's pairwise sum of the rest (eight running sums in blocks of up
    # to 128, halves above), so that the compiled cost equals the numpy one bit for bit
    return values[start] + _pairwise_sum(values, start + 1, count - 1)


def _pairwise_block(values: np.ndarray, start: int, count: int) -> float:
    # numpy's pairwise sum of at most 128 values: in order below 8, else eight running sums
    if count < 8:
        total = 0.0
        for i in range(count):
            total += values[start + i]
        return total
    r0, r1, r2, r3 = values[start], values[start + 1], values[start + 2], values[start + 3]
    r4, r5, r6, r7 = values[start + 4], values[start + 5], values[start + 6], values[start + 7]
    stop = count - count % 8
    for i in range(start + 8, start + stop, 8):
        r0 += values[i]
        r1 += values[i + 1]
        r2 += values[i + 2]
        r3 += values[i + 3]
        r4 += values[i + 4]
        r5 += values[i + 5]
        r6 += values[i + 6]
        r7 += values[i + 7]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(start + stop, start + count):
        total += values[i]
    return total


def _pairwise_sum(values: np.ndarray, start: int, count: int) -> float:
    # numpy's pairwise sum: above 128 values, the sum of the two halves (the first rounded
    # down to a multiple of 8), recursively. Walked with an explicit stack (numba's disk
    # cache does not link recursive functions); the tree, hence every rounding, is numpy's.
    if count <= 128:
        return _pairwise_block(values, start, count)
    frames = np.empty((128, 3), dtype=np.int64)  # start, count, children pushed (0/1)
    sums = np.empty(128)
    n_frames, n_sums = 1, 0
    frames[0, 0], frames[0, 1], frames[0, 2] = start, count, 0
    while n_frames:
        first, size, expanded = (
            frames[n_frames - 1, 0],
            frames[n_frames - 1, 1],
            frames[n_frames - 1, 2],
        )
        if size <= 128:
            sums[n_sums] = _pairwise_block(values, first, size)
            n_sums += 1
            n_frames -= 1
        elif expanded:
            # the halves' sums are the last two (addition of two values is exact-commutative)
            sums[n_sums - 2] = sums[n_sums - 2] + sums[n_sums - 1]
            n_sums -= 1
            n_frames -= 1
        else:
            half = size // 2
            half -= half % 8
            frames[n_frames - 1, 2] = 1
            frames[n_frames, 0], frames[n_frames, 1], frames[n_frames, 2] = first, half, 0
            frames[n_frames + 1, 0], frames[n_frames + 1, 1] = first + half, size - half
            frames[n_frames + 1, 2] = 0
            n_frames += 2
    return sums[0]


def _nearest_two(
    coords: np.ndarray,
    tile_start: np.ndarray,
    members: np.ndarray,
    tile_lower: np.ndarray,
    tile_upper: np.ndarray,
    tile_swarm: np.ndarray,
    agents: np.ndarray,
    alive: np.ndarray,
    need_second: bool,
    best_d2: np.ndarray,
    second_d2: np.ndarray,
    nearest: np.ndarray,
) -> None:
    _nearest_tiles_compiled(
        coords,
        tile_start,
        members,
        tile_lower,
        tile_upper,
        tile_swarm,
        agents,
        alive,
        need_second,
        best_d2,
        second_d2,
        nearest,
        0,
        len(tile_swarm),
    )


def _claim(counter: np.ndarray) -> int:  # pragma: no cover - compiled: the atomic below
    value = counter[0]
    counter[0] += 1
    return value


def _lloyd_search(
    coords: np.ndarray,
    tile_start: np.ndarray,
    members: np.ndarray,
    tile_lower: np.ndarray,
    tile_upper: np.ndarray,
    tile_swarm: np.ndarray,
    agents: np.ndarray,
    alive: np.ndarray,
    need_second: bool,
    swarm_start: np.ndarray,
    swarm_count: np.ndarray,
    swarm_tiles: np.ndarray,
    chunk: int,
    counter: np.ndarray,
    best_d2: np.ndarray,
    second_d2: np.ndarray,
    nearest: np.ndarray,
    cost: np.ndarray,
    finished: np.ndarray,
) -> None:
    # The search in chunks of ``chunk`` swarms, each claimed by an atomic increment of
    # ``counter[0]``, so that two threads calling this on the same arguments share the work
    # (each chunk is searched once, by whichever thread claims it, with the same result);
    # ``finished[0]`` counts the chunks done, atomically, after their results are written.
    # Then, per swarm of the chunk, in the same call (one hand-off of the GIL for a caller
    # on a helper thread), what CoverageTracker does with the result in numpy: flat agent
    # indices, and the Lloyd cost as cost_of computes it (inf distances count 0, reduceat's
    # sum over the swarm's samples divided by their count, NaN for a swarm with no live agent).
    n_swarms, n_agents = alive.shape
    n_chunks = (n_swarms + chunk - 1) // chunk
    widest = 0
    for b in range(n_swarms):
        widest = max(widest, swarm_count[b])
    finite = np.empty(widest)
    while True:
        claimed = _claim(counter)
        if claimed >= n_chunks:
            break
        b0 = claimed * chunk
        b1 = min(n_swarms, b0 + chunk)
        _nearest_tiles_compiled(
            coords,
            tile_start,
            members,
            tile_lower,
            tile_upper,
            tile_swarm,
            agents,
            alive,
            need_second,
            best_d2,
            second_d2,
            nearest,
            swarm_tiles[b0],
            swarm_tiles[b1],
        )
        for b in range(b0, b1):
            first, count = swarm_start[b], swarm_count[b]
            for m in range(first, first + count):
                local = nearest[m]
                nearest[m] = local + b * n_agents if local >= 0 else -1
                value = best_d2[m]
                finite[m - first] = value if np.isfinite(value) else 0.0
            flying = False
            for j in range(n_agents):
                flying = flying or alive[b, j]
            cost[b] = _reduceat_sum(finite, 0, count) / count if flying else np.nan
        _claim(finished)


if _HAVE_NUMBA:
    _box_bounds = numba.njit(cache=True, inline="always")(_box_bounds)
    # separate functions whose array arguments never overlap (the samples, the agents and
    # the tile's own buffers), compiled as such so that their loops over samples vectorize
    _nearest_pass_2d = _jit_noalias(_nearest_pass_2d)
    _nearest_pass = _jit_noalias(_nearest_pass)
    _pairwise_block = numba.njit(cache=True, inline="always")(_pairwise_block)
    _pairwise_sum = numba.njit(cache=True)(_pairwise_sum)
    _reduceat_sum = numba.njit(cache=True)(_reduceat_sum)

    from numba.core import cgutils, types
    from numba.extending import intrinsic

    @intrinsic
    def _fetch_add(typingctx: Any, array: Any) -> Any:
        """``array[0] += 1`` atomically (sequentially consistent); the value before."""
        if not (isinstance(array, types.Array) and array.dtype == types.int64):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            view = context.make_array(signature.args[0])(context, builder, args[0])
            zero = context.get_constant(types.intp, 0)
            pointer = cgutils.get_item_pointer(context, builder, signature.args[0], view, [zero])
            one = context.get_constant(types.int64, 1)
            return builder.atomic_rmw("add", pointer, one, "seq_cst")

        return types.int64(array), codegen

    @intrinsic
    def _fetch_add_by(typingctx: Any, array: Any, value: Any) -> Any:
        """``array[0] += value`` atomically (sequentially consistent); the value before."""
        if not (isinstance(array, types.Array) and array.dtype == types.int64):
            return None
        if not isinstance(value, types.Integer):
            return None

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            view = context.make_array(signature.args[0])(context, builder, args[0])
            zero = context.get_constant(types.intp, 0)
            pointer = cgutils.get_item_pointer(context, builder, signature.args[0], view, [zero])
            amount = context.cast(builder, args[1], signature.args[1], types.int64)
            return builder.atomic_rmw("add", pointer, amount, "seq_cst")

        return types.int64(array, value), codegen

    def _claim_atomic(counter: np.ndarray) -> int:
        return _fetch_add(counter)

    def _fetch_add_value_atomic(counter: np.ndarray, value: int) -> int:
        return _fetch_add_by(counter, value)

    _fetch_add_value = numba.njit(cache=True, inline="always")(_fetch_add_value_atomic)

    _claim = numba.njit(cache=True, inline="always")(_claim_atomic)
_nearest_tiles_compiled = _jit(_nearest_tiles)
_nearest_two_compiled = _jit(_nearest_two)
_lloyd_search_compiled = _jit(_lloyd_search)


def nearest_two_kernel() -> Any:
    """The compiled two-nearest-agents search, or None on the numpy backend.

    Signature ``(coords, tile_start, members, tile_lower, tile_upper, tile_swarm`` (the tiles of
    :func:`sample_tiles`) ``, agents (B, N, n), alive (B, N), need_second, best_d2 (M,),
    second_d2 (M,), nearest (M,) int64) -> None``: for each sample, the squared distance to its
    nearest live agent of its swarm (inf where none) and that agent's index within the swarm
    (-1 where none; the lowest index among equal distances), and, when ``need_second``, the
    squared distance to the second-nearest (inf where there is none; without ``need_second``
    it is not searched and ``second_d2`` is inf).
    """
    return _nearest_two_compiled if _backend == "numba" else None


def lloyd_search_kernel() -> Any:
    """The compiled search with the Lloyd cost, shareable between threads; None on numpy.

    Signature: that of :func:`nearest_two_kernel` up to ``need_second``, then ``swarm_start,
    swarm_count (B,) int64`` (each swarm's rows of the samples), ``swarm_tiles (B + 1,)
    int64`` (each swarm's first tile, :attr:`~swarm_cover_env.observations.TargetSet.swarm_tiles`),
    ``chunk`` (swarms per piece of work), ``counter (1,) int64`` (zero before the first call),
    ``best_d2, second_d2 (M,), nearest (M,) int64, cost (B,), finished (1,) int64`` (zero
    before the first call; counts the chunks done). As the two-nearest search,
    except that ``nearest`` holds flat agent indices ``b·N + j`` (-1 where none), and
    ``cost[b]`` is the Lloyd cost of swarm b (m²): the mean over its samples of the squared
    distance to the nearest live agent, summed as ``np.add.reduceat`` sums (bit for bit), NaN
    for a swarm with no live agent.

    Calls on the same arguments from several threads share the work: each claims chunks of
    swarms by an atomic increment of the counter until none is left, so the arrays are filled
    once every call has returned, with the values one call alone gives. They are also filled
    once ``finished[0]`` reaches the number of chunks, ``ceil(B / chunk)``, which each call
    increments atomically after a chunk's results are written (:func:`await_count` waits
    for it without the GIL).
    """
    return _lloyd_search_compiled if _backend == "numba" else None


PASS_ARGUMENTS = 11  # the shared neighbour pass's arguments, first in _coverage_aside's


def _coverage_aside(*arguments: Any) -> None:
    # The neighbour pass, then the Lloyd search, in one call: a helper thread running it
    # needs the GIL only at its two ends, not between the two
    _neighbours_shared_compiled(*arguments[:PASS_ARGUMENTS])
    _lloyd_search_compiled(*arguments[PASS_ARGUMENTS:])


def _await_count(counter: np.ndarray, target: int, spins: int) -> bool:
    # read atomically (an add of 0), so that what was written before each increment is seen
    for _ in range(spins):
        if _fetch_add_value(counter, 0) >= target:
            return True
    return _fetch_add_value(counter, 0) >= target


def coverage_aside_kernel() -> Any:
    """The neighbour pass and the Lloyd search in one compiled call, or None on numpy.

    Signature: :func:`neighbours_shared_kernel`'s arguments, then
    :func:`lloyd_search_kernel`'s. For a helper thread, which then holds the GIL only to
    start and to end the call; the calling thread joins each part with the part's own kernel
    on the same arguments.
    """
    return _coverage_aside_compiled if _backend == "numba" else None


def await_count(counter: np.ndarray, target: int, spins: int = 2_000_000) -> bool:
    """Wait, without the GIL, until ``counter[0] >= target``; False if it is not after ``spins``.

    For the ``finished`` counters of the shared kernels (:func:`lloyd_search_kernel`,
    :func:`neighbours_shared_kernel`): a busy wait of at most ``spins`` atomic reads (about
    ten milliseconds by default), for work that is about to end; the caller falls back to a
    blocking wait when it returns False. On the numpy backend, a plain read.
    """
    if _backend != "numba":
        return bool(counter[0] >= target)
    return bool(_await_count_compiled(counter, target, spins))


# The step's array glue ---------------------------------------------------------------------
# Broadcast selects and strided writes over (B, N, n) arrays cost numpy tens of microseconds a
# step each at B x N ~ 10^3, more than the arithmetic; these passes do the same operations in
# the same order (the tests hold them equal to their numpy twins bit for bit).
def _command(
    actions: np.ndarray,
    controlled: np.ndarray,
    base: np.ndarray,
    scale: np.ndarray,
    reference: np.ndarray,
    masked: np.ndarray,
    desired: np.ndarray,
) -> None:
    # SwarmBatch.step's action map: actions of agents not controlled are zeroed; a controlled
    # agent is sent to base + a·scale, the others to the reference (whose altitude planar
    # missions keep)
    n_swarms, n_agents, dim = actions.shape
    for b in range(n_swarms):
        factor = scale[b]
        for i in range(n_agents):
            on = controlled[b, i]
            for d in range(dim):
                value = actions[b, i, d] if on else 0.0
                masked[b, i, d] = value
                desired[b, i, d] = base[b, i, d] + value * factor if on else reference[b, i, d]
            for d in range(dim, 3):
                desired[b, i, d] = reference[b, i, d]


def _actions_for(desired: np.ndarray, base: np.ndarray, scale: np.ndarray, out: np.ndarray) -> None:
    # ActionMap.actions: (desired − base) / scale clipped to [-1, 1] (NaN passes, as np.clip
    # lets it), rounded once to float32 as astype rounds
    n_swarms, n_agents, dim = desired.shape
    for b in range(n_swarms):
        factor = scale[b]
        for i in range(n_agents):
            for d in range(dim):
                value = (desired[b, i, d] - base[b, i, d]) / factor
                if value < -1.0:
                    value = -1.0
                elif value > 1.0:
                    value = 1.0
                out[b, i, d] = value


def _local_rewards(
    inside: np.ndarray,
    close: np.ndarray,
    actions: np.ndarray,
    controlled: np.ndarray,
    coverage: np.ndarray,
    in_zone: float,
    collision: float,
    effort: float,
    max_steps: float,
    mix: float,
    out: np.ndarray,
) -> None:
    # RewardModel's team and local terms: local_i = (in_zone·[inside] − collision·close −
    # effort·‖a‖²) / T, the team's mean over controlled agents summed as np.sum sums a row
    # (numpy's pairwise sum from 0), then coverage + (1 − mix)·team + mix·local_i
    n_swarms, n_agents, dim = actions.shape
    local = np.empty(n_agents)
    masked = np.empty(n_agents)
    for b in range(n_swarms):
        count = 0
        for i in range(n_agents):
            square = actions[b, i, 0] * actions[b, i, 0]
            for c in range(1, dim):
                square = square + actions[b, i, c] * actions[b, i, c]
            zone = 1.0 if inside[b, i] else 0.0
            value = (in_zone * zone - collision * close[b, i] - effort * square) / max_steps
            local[i] = value
            masked[i] = value * (1.0 if controlled[b, i] else 0.0)
            count += controlled[b, i]
        team = (0.0 + _pairwise_sum(masked, 0, n_agents)) / max(count, 1) if count > 0 else 0.0
        shared = coverage[b] + (1.0 - mix) * team
        for i in range(n_agents):
            out[b, i] = shared + mix * local[i]


_command_compiled = _jit(_command)
_actions_for_compiled = _jit(_actions_for)
_local_rewards_compiled = _jit(_local_rewards)


def command_kernel() -> Any:
    """The compiled action map of a step, or None on the numpy backend.

    Signature ``(actions (B, N, n), controlled (B, N) bool, base (B, N, n), scale (B,),
    reference (B, N, 3), masked (B, N, n), desired (B, N, 3)) -> None``: ``masked`` the actions
    with those of agents not controlled zeroed, ``desired`` ``base + masked · scale`` for
    controlled agents and the reference for the others, its components past n the reference's.
    """
    return _command_compiled if _backend == "numba" else None


def actions_for_kernel() -> Any:
    """The compiled inverse action map, or None on the numpy backend.

    Signature ``(desired (B, N, n), base (B, N, n), scale (B,), out (B, N, n) float32) ->
    None``: ``(desired − base) / scale`` clipped to [-1, 1].
    """
    return _actions_for_compiled if _backend == "numba" else None


def local_rewards_kernel() -> Any:
    """The compiled team and local reward terms, or None on the numpy backend.

    Signature ``(inside (B, N) bool, close (B, N), actions (B, N, n), controlled (B, N) bool,
    coverage (B,), in_zone, collision, effort, max_steps, mix, out (B, N)) -> None`` (see
    :class:`~swarm_cover_env.rewards.RewardModel`).
    """
    return _local_rewards_compiled if _backend == "numba" else None


# Zone membership ----------------------------------------------------------------------------------
def _ball_contains(
    points: np.ndarray, center: np.ndarray, scale: float, limit: float, out: np.ndarray
) -> None:
    # TargetZone.contains for a disc or ball, operation for operation: the point mapped back
    # by the margin's homothety, its offset from the centre, the squared norm summed
    # component by component (as _RoundZone's numpy test), compared with the (tolerant)
    # squared radius
    n_points, dim = points.shape
    for m in range(n_points):
        total = 0.0
        for d in range(dim):
            c = center[d]
            offset = (c + (points[m, d] - c) / scale) - c
            total = offset * offset if d == 0 else total + offset * offset
        out[m] = total <= limit


_ball_contains_compiled = _jit(_ball_contains)


def ball_contains_kernel() -> Any:
    """The compiled disc/ball membership test, or None on the numpy backend.

    Signature ``(points (M, n), center (n,), scale, limit, out (M,) bool) -> None``: whether
    each point, mapped back by the homothety of ratio ``scale`` about ``center``, lies within
    squared distance ``limit`` of it (see :meth:`~swarm_cover_env.core.zones.TargetZone.contains`).
    """
    return _ball_contains_compiled if _backend == "numba" else None


# Neighbours of each agent -----------------------------------------------------------------------
# Up to this N, all pairs of a swarm in one vectorized pass; above it, a grid of cells. With
# the last step's neighbours as the hint the pass is 2-3x faster than without them and beats
# the grid up to about 1,000 agents in 2D and 1,500 in 3D (B x N ~ 6,000).
BRUTE_FORCE_AGENTS = 1536
GRID_OCCUPANCY = 2.0  # live agents per cell of the grid pass, on average


def _keep_nearest(best: np.ndarray, best_who: np.ndarray, k: int, value: float, mate: int) -> None:
    # (value, mate) into the k kept, sorted by squared distance and then index, if it belongs
    if value < best[k - 1] or (value == best[k - 1] and mate < best_who[k - 1]):
        slot = k - 1
        while slot > 0 and (
            best[slot - 1] > value or (best[slot - 1] == value and best_who[slot - 1] > mate)
        ):
            best[slot] = best[slot - 1]
            best_who[slot] = best_who[slot - 1]
            slot -= 1
        best[slot] = value
        best_who[slot] = mate


def _start_row(
    close: np.ndarray, dist: np.ndarray, who: np.ndarray, row: int, k: int, lost: bool
) -> None:
    # no close mate counted yet; a lost agent's row is final: no neighbours
    for d in range(close.shape[0]):
        close[d, row] = 0.0
    if lost:
        for slot in range(k):
            dist[row, slot] = np.inf
            who[row, slot] = -1


if _HAVE_NUMBA:
    _keep_nearest = numba.njit(cache=True, inline="always")(_keep_nearest)
    _start_row = numba.njit(cache=True, inline="always")(_start_row)


def _grid_neighbours_swarm(
    agents: np.ndarray,
    alive: np.ndarray,
    b: int,
    k: int,
    close_distances: np.ndarray,
    dist: np.ndarray,
    who: np.ndarray,
    close: np.ndarray,
    best: np.ndarray,
    best_who: np.ndarray,
) -> None:
    # One swarm's k nearest live mates and close counts by a uniform grid of cells holding
    # about GRID_OCCUPANCY live agents each: each agent visits the rings of cells around its
    # own, nearest first, and stops once no unvisited agent can be nearer than its k-th, or
    # tie with it (every agent of a cell outside ring r is farther than r cell sides minus a
    # margin for the rounding of the cell index), and once every cell that may hold an agent
    # within the largest close distance is visited; a cell whose box (widened by that margin)
    # is farther than both the current k-th and the largest close distance is skipped.
    # Distances are formed as the all-pairs pass forms them and kept by (squared distance,
    # index), so both give the same values. Degenerate spreads (a line, one point) only make
    # cells hold more agents, never a wrong result.
    _, n_agents, dim = agents.shape
    base = b * n_agents
    n_limits = close_distances.shape[0]
    n_live = 0
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(n_agents):
        if alive[b, i]:
            n_live += 1
            for c in range(dim):
                v = agents[b, i, c]
                lo[c] = min(lo[c], v)
                hi[c] = max(hi[c], v)
    for i in range(n_agents):
        _start_row(close, dist, who, base + i, k, not alive[b, i])
    if n_live == 0:
        return
    # the cell side for GRID_OCCUPANCY agents a cell over the axes the swarm spans (a planar
    # swarm given with z = 0 spans two)
    volume, spanned, widest_extent = 1.0, 0, 0.0
    for c in range(dim):
        extent = hi[c] - lo[c]
        widest_extent = max(widest_extent, extent)
    for c in range(dim):
        extent = hi[c] - lo[c]
        if extent > 1e-9 * max(widest_extent, 1.0):
            volume *= extent
            spanned += 1
    side = 1.0
    if spanned:
        side = max((volume * GRID_OCCUPANCY / n_live) ** (1.0 / spanned), 1e-9)
    shape = np.ones(3, dtype=np.int64)
    while True:  # at most about 4 cells per live agent, whatever the spread's shape
        n_cells = 1
        for c in range(dim):
            shape[c] = int((hi[c] - lo[c]) / side) + 1
            n_cells *= shape[c]
        if n_cells <= 4 * n_live + 8:
            break
        side *= 1.5
    cell_of = np.empty(n_agents, dtype=np.int64)
    coords = np.zeros((n_agents, 3), dtype=np.int64)
    starts = np.zeros(n_cells + 1, dtype=np.int64)
    for i in range(n_agents):
        if not alive[b, i]:
            cell_of[i] = -1
            continue
        for c in range(dim):
            q = int((agents[b, i, c] - lo[c]) / side)
            q = min(max(q, 0), shape[c] - 1)
            coords[i, c] = q
        key = (coords[i, 0] * shape[1] + coords[i, 1]) * shape[2] + coords[i, 2]
        cell_of[i] = key
        starts[key + 1] += 1
    for cell in range(n_cells):
        starts[cell + 1] += starts[cell]
    members = np.empty(n_live, dtype=np.int64)
    fill = starts[:-1].copy()
    for i in range(n_agents):  # in index order: each cell's members sorted by index
        if cell_of[i] >= 0:
            members[fill[cell_of[i]]] = i
            fill[cell_of[i]] += 1
    # the members' coordinates in cell order, contiguous (planar: z = 0)
    px, py, pz = np.empty(n_live), np.empty(n_live), np.zeros(n_live)
    for m in range(n_live):
        px[m] = agents[b, members[m], 0]
        py[m] = agents[b, members[m], 1]
        if dim == 3:
            pz[m] = agents[b, members[m], 2]
    counts = np.zeros(max(n_limits, 1))
    limits = close_distances * close_distances
    reach = 0.0
    for d in range(n_limits):
        reach = max(reach, close_distances[d])
    # rings every close count needs: an agent in a cell R + 1 cells away along an axis is
    # more than R sides away along it (up to the rounding of the cell index), and R sides
    # exceed the reach by a margin
    close_rings = 0
    if n_limits:
        close_rings = int(reach / side) + 1
        if close_rings * side - reach < 1e-6 * side:
            close_rings += 1
    widest = max(shape[0], max(shape[1], shape[2]))
    reach2 = reach * reach if n_limits else -1.0
    margin = 1e-9 * side
    for i in range(n_agents):
        if not alive[b, i]:
            continue
        row = base + i
        xi = agents[b, i, 0]
        yi = agents[b, i, 1]
        zi = agents[b, i, 2] if dim == 3 else 0.0
        for slot in range(k):
            best[slot] = np.inf
            best_who[slot] = -1
        for d in range(n_limits):
            counts[d] = 0.0
        cx, cy, cz = coords[i, 0], coords[i, 1], coords[i, 2]
        r = 0
        while True:
            # the cells at Chebyshev distance r from (cx, cy, cz), within the grid
            for gx in range(max(cx - r, 0), min(cx + r, shape[0] - 1) + 1):
                for gy in range(max(cy - r, 0), min(cy + r, shape[1] - 1) + 1):
                    on_shell_xy = abs(gx - cx) == r or abs(gy - cy) == r
                    for gz in range(max(cz - r, 0), min(cz + r, shape[2] - 1) + 1):
                        if not (on_shell_xy or abs(gz - cz) == r):
                            continue
                        cell = (gx * shape[1] + gy) * shape[2] + gz
                        if starts[cell] == starts[cell + 1]:
                            continue
                        # the cell's box, widened by the margin, against what is still wanted
                        gap2 = 0.0
                        for c in range(dim):
                            g = gx if c == 0 else (gy if c == 1 else gz)
                            at = xi if c == 0 else (yi if c == 1 else zi)
                            below = lo[c] + g * side - margin - at
                            above = at - (lo[c] + (g + 1) * side + margin)
                            gap = max(below, max(above, 0.0))
                            gap2 += gap * gap
                        far = gap2 * (1.0 - 1e-9)
                        if (not k or far > best[k - 1]) and far > reach2:
                            continue
                        for m in range(starts[cell], starts[cell + 1]):
                            j = members[m]
                            if j == i:
                                continue
                            dx = px[m] - xi
                            dy = py[m] - yi
                            dz = pz[m] - zi
                            value = dx * dx + dy * dy + dz * dz + 0.0
                            for d in range(n_limits):
                                counts[d] += value <= limits[d]
                            if k:
                                _keep_nearest(best, best_who, k, value, j)
            if r >= widest:
                break  # every cell visited
            # unvisited agents lie in cells at distance > r: farther than r sides (less the
            # margin), in every coordinate of at least one axis
            cover = r * side - margin  # margin: the rounding of the cell index
            done_knn = (not k) or (cover > 0.0 and best[k - 1] < cover * cover)
            if done_knn and r >= close_rings:
                break
            r += 1
        for d in range(n_limits):
            close[d, row] = counts[d]
        for slot in range(k):
            dist[row, slot] = np.sqrt(best[slot])
            who[row, slot] = base + best_who[slot] if best[slot] < np.inf else -1


_grid_neighbours_swarm = _jit(_grid_neighbours_swarm)


def _all_pairs_swarms(
    agents: np.ndarray,
    alive: np.ndarray,
    k: int,
    close_distances: np.ndarray,
    hint: np.ndarray,
    dist: np.ndarray,
    who: np.ndarray,
    close: np.ndarray,
    swarm_first: int,
    swarm_stop: int,
) -> None:
    # Per live agent, the squared distances to its whole swarm in one branch-free loop (it
    # vectorizes; lost agents and itself at inf), then the close counts (integer sums, which
    # vectorize where a float sum could not) and a k-best selection in index order. The
    # insertion shifts only past strictly larger values, so equal distances stay in index
    # order (the tie rule of StepFrame.neighbours_k); the square root is taken of the k kept.
    # The hint (last step's neighbours, or anything) bounds the k-th distance from above: the
    # k-th smallest distance to the distinct hinted mates of the row's swarm. When exactly k
    # agents lie within that bound (a count that vectorizes), the hinted ones are the k
    # nearest, already sorted by distance and index; otherwise every agent at or under the
    # bound is visited in index order. Either way the result does not depend on the hint.
    # Planar missions use a zero third coordinate (adding 0.0 is exact). Swarms
    # swarm_first to swarm_stop - 1 only.
    _, n_agents, dim = agents.shape
    limits = close_distances * close_distances
    n_limits = len(limits)
    n_hint = hint.shape[1]
    ax, ay, az = np.empty(n_agents), np.empty(n_agents), np.zeros(n_agents)
    barrier = np.empty(n_agents)  # 0 for live agents, inf for lost ones
    squared = np.empty(n_agents)
    best = np.empty(max(k, 1))
    best_who = np.empty(max(k, 1), dtype=np.int64)
    for b in range(swarm_first, swarm_stop):
        base = b * n_agents
        for i in range(n_agents):
            ax[i], ay[i] = agents[b, i, 0], agents[b, i, 1]
            if dim == 3:
                az[i] = agents[b, i, 2]
            barrier[i] = 0.0 if alive[b, i] else np.inf
        for i in range(n_agents):
            row = base + i
            for d in range(n_limits):
                close[d, row] = 0.0
            if not alive[b, i]:
                for slot in range(k):
                    dist[row, slot] = np.inf
                    who[row, slot] = -1
                continue
            xi, yi, zi = ax[i], ay[i], az[i]
            for j in range(n_agents):
                dx, dy, dz = ax[j] - xi, ay[j] - yi, az[j] - zi
                squared[j] = dx * dx + dy * dy + dz * dz + barrier[j]
            squared[i] = np.inf
            for d in range(n_limits):
                limit, total = limits[d], 0
                for j in range(n_agents):
                    total += squared[j] <= limit
                close[d, row] = total
            if k == 0:
                continue
            for slot in range(k):
                best[slot] = np.inf
                best_who[slot] = -1
            for h in range(n_hint):
                j = hint[row, h] - base
                if hint[row, h] < 0 or j < 0 or j >= n_agents:
                    continue  # no mate, or not of this swarm: no bound from it
                seen = False
                for slot in range(k):
                    seen = seen or best_who[slot] == j
                if seen:
                    continue  # a repeated mate would bound the k-th distance too low
                # (_keep_nearest's insertion, written out: calling it here made this pass
                # 1.7x slower at N = 95, its loops compiled worse)
                value = squared[j]
                if value < best[k - 1] or (value == best[k - 1] and j < best_who[k - 1]):
                    slot = k - 1
                    while slot > 0 and (
                        best[slot - 1] > value
                        or (best[slot - 1] == value and best_who[slot - 1] > j)
                    ):
                        best[slot] = best[slot - 1]
                        best_who[slot] = best_who[slot - 1]
                        slot -= 1
                    best[slot] = value
                    best_who[slot] = j
            bound = best[k - 1]  # inf when the hint holds fewer than k usable mates
            # the hinted mates (distinct) are the answer when no other agent is within the
            # bound: then they are all the agents within it
            confirmed = bound < np.inf
            if confirmed:
                within = 0
                for j in range(n_agents):
                    within += squared[j] <= bound
                confirmed = within == k
            if not confirmed:
                for slot in range(k):
                    best[slot] = np.inf
                    best_who[slot] = -1
                for j in range(n_agents):
                    value = squared[j]
                    if value <= bound and value < best[k - 1]:
                        slot = k - 1
                        while slot > 0 and best[slot - 1] > value:
                            best[slot] = best[slot - 1]
                            best_who[slot] = best_who[slot - 1]
                            slot -= 1
                        best[slot] = value
                        best_who[slot] = j
            for slot in range(k):
                dist[row, slot] = np.sqrt(best[slot])
                who[row, slot] = base + best_who[slot] if best[slot] < np.inf else -1


_all_pairs_swarms = _jit(_all_pairs_swarms)


def _neighbours_swarms(*arguments: Any) -> None:
    # _all_pairs_swarms's arguments; swarms above BRUTE_FORCE_AGENTS by the grid pass
    agents, alive, k, close_distances, _, dist, who, close, first, stop = arguments
    if agents.shape[1] <= BRUTE_FORCE_AGENTS:
        _all_pairs_swarms(*arguments)
        return
    kept = np.empty(max(k, 1))
    kept_who = np.empty(max(k, 1), dtype=np.int64)
    for b in range(first, stop):
        _grid_neighbours_swarm(
            agents, alive, b, k, close_distances, dist, who, close, kept, kept_who
        )


_neighbours_swarms = _jit(_neighbours_swarms)


def _neighbours(*arguments: Any) -> None:
    # neighbours_kernel's arguments (agents, alive, k, close_distances, hint, dist, who, close)
    _neighbours_swarms(*arguments, 0, len(arguments[1]))


def _neighbours_shared(*arguments: Any) -> None:
    # neighbours_kernel's arguments, then chunk, counter and finished: the pass in chunks of
    # ``chunk`` swarms, claimed and counted as in _lloyd_search. A thread that needs the
    # result joins the one running it instead of waiting, and each swarm is passed once,
    # with the same values.
    n_swarms, chunk, counter, finished = (
        len(arguments[1]),
        arguments[8],
        arguments[9],
        arguments[10],
    )
    n_chunks = (n_swarms + chunk - 1) // chunk
    while True:
        claimed = _claim(counter)
        if claimed >= n_chunks:
            break
        b0 = claimed * chunk
        _neighbours_swarms(*arguments[:8], b0, min(n_swarms, b0 + chunk))
        _claim(finished)


_neighbours_compiled = _jit(_neighbours)
_neighbours_shared_compiled = _jit(_neighbours_shared)
_coverage_aside_compiled = _jit(_coverage_aside)
_await_count_compiled = _jit(_await_count)


def neighbours_kernel(n_agents: int) -> Any:
    """The compiled neighbour pass for swarms of ``n_agents``, or None on the numpy backend.

    The numpy backend uses a k-d tree. Swarms of up to :data:`BRUTE_FORCE_AGENTS` agents are
    passed all pairs at once, larger ones on a grid of cells; both give the same values.
    Signature ``(agents (B, N, n), alive (B, N), k, close_distances (D,), hint (B·N, h) int64,
    dist (B·N, k), who (B·N, k) int64, close (D, B·N)) -> None``: each live agent's k nearest
    other live agents of its swarm, by squared distance and then index (distances in m, inf
    where fewer exist; flat indices ``b·N + j``, -1 there), and for each distance the number
    of them within it (inclusive). Rows of lost agents are inf, -1 and 0. ``hint`` holds flat
    indices of likely neighbours (the last step's ``who``; -1 or other swarms' are ignored, and
    ``h`` may be 0): it makes the all-pairs pass faster, never different (the grid pass does
    not read it).
    """
    if _backend != "numba":
        return None
    return _neighbours_compiled


def neighbours_shared_kernel(n_agents: int) -> Any:
    """The neighbour pass of :func:`neighbours_kernel`, shareable between threads, or None.

    None where :func:`neighbours_kernel` is. Signature: that kernel's, then ``chunk`` (swarms
    per piece of work), ``counter (1,) int64`` and ``finished (1,) int64`` (both zero before
    the first call). Calls on the same arguments from several threads share the work, as
    :func:`lloyd_search_kernel`'s do: the arrays are filled once every call has returned, or
    once ``finished[0]`` reaches ``ceil(B / chunk)``, with the values of one call alone.
    """
    if neighbours_kernel(n_agents) is None:
        return None
    return _neighbours_shared_compiled


# Observations -----------------------------------------------------------------------------------
def _observe(
    state: np.ndarray,
    dim: int,
    thrust_scale: float,
    g: float,
    mentors: np.ndarray,
    neighbours: np.ndarray,
    count: np.ndarray,
    moment: np.ndarray,
    roles: np.ndarray,
    alive: np.ndarray,
    center: np.ndarray,
    scales: np.ndarray,
    radius: float,
    max_count: np.ndarray,
    tau: float,
    beta: np.ndarray,
    n_roles: int,
    bound: float,
    out: np.ndarray,
) -> None:
    # Mirrors Observer.observe feature by feature, every value formed by the same operations
    # in the same order (see that method for what each block means); the layout is the
    # Observer's. ``scales`` holds per swarm L and the velocity, acceleration and jerk scales.
    n_swarms, n_agents, _ = state.shape
    n_mentors = mentors.shape[2]
    k = neighbours.shape[2]
    chain = np.empty((n_agents, 4, 3))
    # the attitude angles copied to a contiguous buffer, so that the trig pass vectorizes
    # (state is a strided view)
    angles = np.empty((3, n_agents))
    sines, cosines = np.empty((3, n_agents)), np.empty((3, n_agents))
    # a row is formed in float64 locals that no store to ``out`` can alias, then written once
    vals = np.empty(out.shape[2])
    for b in range(n_swarms):
        scale, vel_scale, acc_scale, jerk_scale = (
            scales[b, 0],
            scales[b, 1],
            scales[b, 2],
            scales[b, 3],
        )
        for c in range(3):
            for i in range(n_agents):
                angles[c, i] = state[b, i, 6 + c]
        _sincos_rows(angles, sines, cosines)
        for i in range(n_agents):
            x = state[b, i]
            sphi, stheta, spsi = sines[0, i], sines[1, i], sines[2, i]
            cphi, ctheta, cpsi = cosines[0, i], cosines[1, i], cosines[2, i]
            p = x[12] * thrust_scale
            pd = x[13] * thrust_scale
            bx, by, bz = stheta * cphi, -sphi, ctheta * cphi
            wx, wy, wz = ctheta * x[9], x[10], x[11] - stheta * x[9]
            cx = wy * bz - wz * by
            cy = wz * bx - wx * bz
            cz = wx * by - wy * bx
            for c in range(3):
                chain[i, 0, c] = x[c]
                chain[i, 1, c] = x[3 + c]
            ux, uy = p * bx, p * by
            chain[i, 2, 0] = cpsi * ux - spsi * uy
            chain[i, 2, 1] = spsi * ux + cpsi * uy
            chain[i, 2, 2] = p * bz - g
            ux, uy = pd * bx + p * cx, pd * by + p * cy
            chain[i, 3, 0] = cpsi * ux - spsi * uy
            chain[i, 3, 1] = spsi * ux + cpsi * uy
            chain[i, 3, 2] = pd * bz + p * cz
        for i in range(n_agents):
            row = out[b, i]
            if not alive[b, i]:
                row[:] = 0.0
                continue
            for c in range(dim):
                vals[c] = (chain[i, 0, c] - center[b, c]) / scale
                vals[c + dim] = chain[i, 1, c] / vel_scale
                vals[c + 2 * dim] = chain[i, 2, c] / acc_scale
                vals[c + 3 * dim] = chain[i, 3, c] / jerk_scale
            f = 4 * dim
            has = mentors[b, i, 0] >= 0
            for q in range(n_mentors):
                j = mentors[b, i, q]
                j = j if j >= 0 else i
                for c in range(dim):
                    vals[f] = (chain[j, 0, c] - chain[i, 0, c]) / scale if has else 0.0
                    f += 1
            vals[f] = 1.0 if has else 0.0
            f += 1
            for q in range(k):
                flat = neighbours[b, i, q]
                if flat >= 0:  # a mate of this swarm, whose chain holds its state's values
                    mate = flat - b * n_agents
                    for c in range(dim):
                        vals[f + c] = (chain[mate, 0, c] - chain[i, 0, c]) / scale
                        vals[f + dim + c] = (chain[mate, 1, c] - chain[i, 1, c]) / vel_scale
                else:  # none: agent 0 of swarm 0 times zero, as the numpy path
                    for c in range(dim):
                        rel = (state[0, 0, c] - chain[i, 0, c]) / scale
                        vals[f + c] = rel * 0.0
                        rel = (state[0, 0, 3 + c] - chain[i, 1, c]) / vel_scale
                        vals[f + dim + c] = rel * 0.0
                f += 2 * dim
            sensed = count[b, i] > 1e-9
            weight = max(count[b, i], 1e-9)
            for c in range(dim):
                centroid = moment[b, i, c] / weight if sensed else chain[i, 0, c]
                vals[f] = (centroid - chain[i, 0, c]) / radius
                f += 1
            vals[f] = count[b, i] / max_count[b]
            vals[f + 1] = tau
            vals[f + 2] = beta[b]
            f += 3
            for q in range(n_roles):
                vals[f + q] = 1.0 if roles[b, i] == q else 0.0
            f += n_roles
            # clipped on the way out (the clip commutes with the rounding to float32)
            for c in range(f):
                value = vals[c]
                row[c] = bound if value > bound else (-bound if value < -bound else value)


_observe_compiled = _jit(_observe)


def observe_kernel() -> Any:
    """The compiled observation builder, or None on the numpy backend.

    Used by :meth:`swarm_cover_env.observations.Observer.observe`, which documents the
    features; it writes every feature but the optional reference block into ``out (B, N, D)``
    (float32, or float64), clipped to ``±bound``, rows of lost agents zero.
    """
    return _observe_compiled if _backend == "numba" else None


# Sensing field ----------------------------------------------------------------------------------
def _field_read(
    positions: np.ndarray,
    origin: np.ndarray,
    shape: np.ndarray,
    strides: np.ndarray,
    offset: np.ndarray,
    spacing: float,
    corners: np.ndarray,
    node_count: np.ndarray,
    node_moment: np.ndarray,
    count: np.ndarray,
    moment: np.ndarray,
) -> None:
    # Mirrors SensingField.read (multilinear interpolation), corner by corner in its order,
    # each axis in scalars (planar missions skip z); ``positions`` may be a strided view.
    n_swarms, n_agents, dim = positions.shape
    n_corners = corners.shape[0]
    for b in range(n_swarms):
        ox, oy, oz = origin[b, 0], origin[b, 1], origin[b, dim - 1]
        tx, ty, tz = shape[b, 0] - 1, shape[b, 1] - 1, shape[b, dim - 1] - 1
        sx, sy, sz = strides[b, 0], strides[b, 1], strides[b, dim - 1]
        base = offset[b]
        for i in range(n_agents):
            u = min(max((positions[b, i, 0] - ox) / spacing, 0.0), float(tx))
            c = min(np.floor(u), float(tx - 1))
            cx, fx = int(c), u - c
            u = min(max((positions[b, i, 1] - oy) / spacing, 0.0), float(ty))
            c = min(np.floor(u), float(ty - 1))
            cy, fy = int(c), u - c
            cz, fz = 0, 0.0
            if dim == 3:
                u = min(max((positions[b, i, 2] - oz) / spacing, 0.0), float(tz))
                c = min(np.floor(u), float(tz - 1))
                cz, fz = int(c), u - c
            # sums in locals (the output arrays may alias nothing, but the compiler cannot
            # know): the same additions in the same order as the numpy path
            total, mx, my, mz = 0.0, 0.0, 0.0, 0.0
            for q in range(n_corners):
                kx, ky = corners[q, 0], corners[q, 1]
                weight = fx if kx else 1.0 - fx
                weight *= fy if ky else 1.0 - fy
                node = (cx + kx) * sx + (cy + ky) * sy
                if dim == 3:
                    kz = corners[q, 2]
                    weight *= fz if kz else 1.0 - fz
                    node += (cz + kz) * sz
                node += base
                total += weight * node_count[node]
                mx += weight * node_moment[node, 0]
                my += weight * node_moment[node, 1]
                if dim == 3:
                    mz += weight * node_moment[node, 2]
            count[b, i] = total
            moment[b, i, 0] = mx
            moment[b, i, 1] = my
            if dim == 3:
                moment[b, i, 2] = mz


_field_read_compiled = _jit(_field_read)


def field_read_kernel() -> Any:
    """The compiled sensing-field interpolation, or None on the numpy backend.

    Used by :meth:`swarm_cover_env.observations.SensingField.read` (same arguments as its
    attributes; writes ``count (B, N)`` and ``moment (B, N, n)``).
    """
    return _field_read_compiled if _backend == "numba" else None


# Poisson-disk acceptance ------------------------------------------------------------------------
def _poisson_accept(
    grid: np.ndarray,
    grid_size: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    cell_size: float,
    radius_squared: float,
    candidates: np.ndarray,
    budget: int,
    accepted: np.ndarray,
) -> int:
    # SciPy's PoissonDisk._random (1.17) tests each candidate of a centre in turn: inside the
    # bounds, an empty own cell, and no sample within the radius in the 5^d cells around it
    # (float32 grid values promoted to float64, squares summed axis by axis, NaN cells never
    # closer). An accepted candidate enters the grid at once, so later candidates see it.
    n_candidates, dim = candidates.shape
    cell = np.empty(dim, dtype=np.int64)
    low = np.empty(dim, dtype=np.int64)
    high = np.empty(dim, dtype=np.int64)
    at = np.empty(dim, dtype=np.int64)
    strides = np.empty(dim, dtype=np.int64)
    stride = 1
    for d in range(dim - 1, -1, -1):
        strides[d] = stride
        stride *= grid_size[d]
    count = 0
    for c in range(n_candidates):
        if count >= budget:
            break
        outside = False
        for d in range(dim):
            if candidates[c, d] > upper[d] or candidates[c, d] < lower[d]:
                outside = True
        if outside:
            continue
        own = 0
        for d in range(dim):
            cell[d] = int((candidates[c, d] - lower[d]) / cell_size)
            # a candidate exactly on the upper bound lands one past the grid (SciPy indexes
            # out of range there); it is clamped into the last cell
            cell[d] = min(cell[d], grid_size[d] - 1)
            own += cell[d] * strides[d]
            low[d] = max(cell[d] - 2, 0)
            high[d] = min(cell[d] + 3, grid_size[d])
            at[d] = low[d]
        if not np.isnan(grid[own, 0]):
            continue
        near = False
        while True:
            flat = 0
            for d in range(dim):
                flat += at[d] * strides[d]
            total = 0.0
            for d in range(dim):
                gap = candidates[c, d] - np.float64(grid[flat, d])
                total += gap * gap
            if total < radius_squared:
                near = True
                break
            d = dim - 1
            while d >= 0:
                at[d] += 1
                if at[d] < high[d]:
                    break
                at[d] = low[d]
                d -= 1
            if d < 0:
                break
        if near:
            continue
        for d in range(dim):
            grid[own, d] = np.float32(candidates[c, d])
        accepted[count] = c
        count += 1
    return count


_poisson_accept_compiled = _jit(_poisson_accept)


def poisson_accept_kernel() -> Any:
    """The compiled Poisson-disk candidate test, or None on the numpy backend.

    Signature ``(grid (cells, d) float32, grid_size (d,) int64, lower (d,), upper (d,),
    cell_size, radius_squared, candidates (m, d), budget, accepted (m,) int64) -> count``:
    the candidates SciPy's ``PoissonDisk`` would accept, in order, at most ``budget``, their
    rows in ``accepted[:count]``; accepted candidates are written into ``grid`` (C order over
    the cells). Used by :func:`swarm_cover_env.core.formations.poisson_disk_sample`.
    """
    return _poisson_accept_compiled if _backend == "numba" else None
