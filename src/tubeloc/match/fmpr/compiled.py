"""FMPR's per-frame kernels compiled with numba (``kernels = "numba"``, the ``[fast]`` extra).

The same answers as the numpy kernels they replace (:mod:`.kernels` holds both sets), bit for
bit: every float operation of the numpy path is done here in the same order on the same
types (no ``fastmath``, so LLVM neither reorders nor fuses them). Where numpy's order is not
a plain loop it is reproduced: :func:`_pairwise` is numpy's pairwise summation (what
``ndarray.sum`` does over a contiguous axis), a sum over axis 0 is a running sum over the
rows, and ``np.exp`` / ``math.log`` are the C library's (numpy's own SIMD ``exp`` is only
built for AVX-512 CPUs; on such a CPU the last bit of a few values may differ). Matrix
products (``@``: OpenBLAS, with its own blocking and FMA) stay numpy calls between the
kernels. Integer sums (the APDs, the descriptors' box sums) are exact in any order.

What is compiled (``benchmarks/fmpr_profile.py`` showed where the time went, results §9.11):

* :func:`apd_into` — the APD of the query's shifts to a block of reference rows (SSE2
  ``psadbw`` on x86-64, a plain loop elsewhere);
* :func:`area_descriptors` — the lowres area sampling read off the ``uint8`` frame (weighted
  row strips, then weighted columns: no 640 × 480 integral image), patch-normalized, for the
  query descriptor and the motion region;
* the belief's frame (:class:`CompiledBelief`): the speed transition's row sums and the band
  shift after numpy's ``@``, then predictive likelihood, update and the moving-frame factor
  in one call, with the read-outs (position marginal, its argmax, speed sums) kept for
  ``map_row`` / ``answer`` / ``confidence`` / ``velocity``; the transition's rebuild.

Compiled with ``cache=True``: numba keeps the machine code in ``__pycache__`` next to this
file, or, where that is not writable, in its user-wide cache (``NUMBA_CACHE_DIR`` overrides
both). The first import on a machine compiles (results §9.11 gives the time); later processes
load the cache.
"""

from __future__ import annotations

import math
import platform
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array

from tubeloc.match.fmpr.belief import SequenceBelief

__all__ = [
    "CompiledBelief",
    "apd_blocks",
    "apd_into",
    "area_descriptors",
    "pairwise_sum",
    "strided_sum",
    "strided_sum4",
]

_X86 = platform.machine().lower() in ("x86_64", "amd64")

# ---- exact sums ------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _leaf(a: Any, start: int, n: int, stride: int) -> float:
    """numpy's pairwise sum of ``a[start + i * stride]``, ``i < n`` for ``n <= 128``
    (``pairwise_sum`` in numpy's ``loops_utils.h``: 8 accumulators, then the rest)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[start + i * stride]
        return res
    r0 = a[start]
    r1 = a[start + stride]
    r2 = a[start + 2 * stride]
    r3 = a[start + 3 * stride]
    r4 = a[start + 4 * stride]
    r5 = a[start + 5 * stride]
    r6 = a[start + 6 * stride]
    r7 = a[start + 7 * stride]
    i = 8
    stop = n - n % 8
    while i < stop:
        at = start + i * stride
        r0 += a[at]
        r1 += a[at + stride]
        r2 += a[at + 2 * stride]
        r3 += a[at + 3 * stride]
        r4 += a[at + 4 * stride]
        r5 += a[at + 5 * stride]
        r6 += a[at + 6 * stride]
        r7 += a[at + 7 * stride]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[start + i * stride]
        i += 1
    return res


# Above 128 values numpy halves the range (the first half a multiple of 8) and adds the two
# sums. Written as a chain of levels, each splitting once, not as a recursion: numba's cache
# does not keep recursive functions (relinking them aborts).


@numba.njit(cache=True, nogil=True)
def _level1(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _leaf(a, start, n2, stride) + _leaf(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level2(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level1(a, start, n2, stride) + _level1(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level3(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level2(a, start, n2, stride) + _level2(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level4(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level3(a, start, n2, stride) + _level3(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level5(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level4(a, start, n2, stride) + _level4(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level6(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level5(a, start, n2, stride) + _level5(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level7(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level6(a, start, n2, stride) + _level6(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level8(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level7(a, start, n2, stride) + _level7(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level9(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level8(a, start, n2, stride) + _level8(a, start + n2 * stride, n - n2, stride)


@numba.njit(cache=True, nogil=True)
def _level10(a: Any, start: int, n: int, stride: int) -> float:
    if n <= 128:
        return _leaf(a, start, n, stride)
    n2 = n // 2
    n2 -= n2 % 8
    return _level9(a, start, n2, stride) + _level9(a, start + n2 * stride, n - n2, stride)


PAIRWISE_MAX = 50_000  # values the ten levels split down to 128 (a belief holds ~4 000)


@numba.njit(cache=True, nogil=True)
def _pairwise(a: Any, start: int, n: int, stride: int) -> float:
    """numpy's pairwise sum of ``a[start + i * stride]``, ``i < n`` (what ``ndarray.sum``
    does over a contiguous axis), ``n <= PAIRWISE_MAX``."""
    return _level10(a, start, n, stride)


@numba.njit(cache=True, nogil=True)
def pairwise_sum(a: Any) -> float:
    """``a.sum()`` of a contiguous 1-D float64 array, as numpy computes it."""
    return _pairwise(a, 0, a.shape[0], 1)


@numba.njit(cache=True, nogil=True)
def _argmax(a: Any) -> int:
    """``np.argmax`` (the first maximum; the first NaN wins, as in numpy)."""
    best = 0
    top = a[0]
    if top != top:
        return 0
    for i in range(1, a.shape[0]):
        v = a[i]
        if v != v:
            return i
        if v > top:
            top = v
            best = i
    return best


@numba.njit(cache=True, nogil=True)
def _sums_into(rows_of: Any, columns_of: Any, pv: Any, marginal: Any) -> None:
    """``rows_of.sum(axis=1)`` into ``pv`` (numpy's pairwise order) and
    ``columns_of.sum(axis=0)`` into ``marginal`` (row after row, as numpy adds them)."""
    n_v, width = rows_of.shape
    flat = rows_of.reshape(n_v * width)
    for i in range(n_v):
        pv[i] = _pairwise(flat, i * width, width, 1)
    for j in range(width):
        marginal[j] = 0.0
    for i in range(n_v):
        for j in range(width):
            marginal[j] += columns_of[i, j]


@numba.njit(cache=True, nogil=True)
def _readouts(belief: Any, pv: Any, marginal: Any) -> tuple[float, int]:
    """Speed sums ``belief.sum(axis=1)`` into ``pv`` (returns their total) and the position
    marginal ``belief.sum(axis=0)`` into ``marginal`` (returns its argmax)."""
    _sums_into(belief, belief, pv, marginal)
    return _pairwise(pv, 0, pv.size, 1), _argmax(marginal)


# ---- APD -----------------------------------------------------------------------------------

_I64 = ir.IntType(64)
_V16 = ir.VectorType(ir.IntType(8), 16)
_V2 = ir.VectorType(_I64, 2)


@intrinsic
def _psadbw_run(typingctx: Any, a: Any, ia: Any, b: Any, ib: Any, n: Any) -> Any:
    """``Σ |a[ia + i] − b[ib + i]|`` over ``i < n`` (``uint8`` arrays, ``n`` a multiple of 32):
    a loop of SSE2 ``psadbw`` (every x86-64 CPU has it), two accumulators."""
    sig = types.int64(a, ia, b, ib, n)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        aval, iav, bval, ibv, nv = args
        pa = builder.gep(make_array(signature.args[0])(context, builder, aval).data, [iav])
        pb = builder.gep(make_array(signature.args[2])(context, builder, bval).data, [ibv])
        fnty = ir.FunctionType(_V2, [_V16, _V16])
        psad = cgutils.get_or_insert_function(builder.module, fnty, "llvm.x86.sse2.psad.bw")
        zero = ir.Constant(_V2, None)
        entry = builder.block
        loop = builder.append_basic_block("sad.loop")
        done = builder.append_basic_block("sad.done")
        builder.cbranch(builder.icmp_signed(">", nv, ir.Constant(_I64, 0)), loop, done)
        builder.position_at_end(loop)
        i = builder.phi(_I64)
        acc0 = builder.phi(_V2)
        acc1 = builder.phi(_V2)

        def chunk(off: Any) -> Any:
            x = builder.load(builder.bitcast(builder.gep(pa, [off]), _V16.as_pointer()), align=1)
            y = builder.load(builder.bitcast(builder.gep(pb, [off]), _V16.as_pointer()), align=1)
            return builder.call(psad, [x, y])

        next0 = builder.add(acc0, chunk(i))
        next1 = builder.add(acc1, chunk(builder.add(i, ir.Constant(_I64, 16))))
        i_next = builder.add(i, ir.Constant(_I64, 32))
        builder.cbranch(builder.icmp_signed("<", i_next, nv), loop, done)
        i.add_incoming(ir.Constant(_I64, 0), entry)
        i.add_incoming(i_next, loop)
        acc0.add_incoming(zero, entry)
        acc0.add_incoming(next0, loop)
        acc1.add_incoming(zero, entry)
        acc1.add_incoming(next1, loop)
        builder.position_at_end(done)
        f0 = builder.phi(_V2)
        f1 = builder.phi(_V2)
        f0.add_incoming(zero, entry)
        f0.add_incoming(next0, loop)
        f1.add_incoming(zero, entry)
        f1.add_incoming(next1, loop)
        total = builder.add(f0, f1)
        lane = ir.IntType(32)
        return builder.add(
            builder.extract_element(total, ir.Constant(lane, 0)),
            builder.extract_element(total, ir.Constant(lane, 1)),
        )

    return sig, codegen


if _X86:

    @numba.njit(cache=True, nogil=True)
    def _sad(a: Any, ia: int, b: Any, ib: int, n: int) -> int:
        body = n - n % 32
        s: int = _psadbw_run(a, ia, b, ib, body)  # type: ignore[call-arg]
        for c in range(body, n):
            x = a[ia + c]
            y = b[ib + c]
            s += x - y if x > y else y - x
        return s

else:  # pragma: no cover - other architectures: a plain loop

    @numba.njit(cache=True, nogil=True)
    def _sad(a: Any, ia: int, b: Any, ib: int, n: int) -> int:
        s = 0
        for c in range(n):
            x = a[ia + c]
            y = b[ib + c]
            s += x - y if x > y else y - x
        return s


@numba.njit(cache=True, nogil=True)
def apd_into(query: Any, block: Any, out: Any, at: int) -> int:
    """The APD (eq. 3.1–3.3) of the query's shifts ``(n_shift, dim) uint8`` to every row of
    ``block (m, dim) uint8`` into ``out[at : at + m]`` (float32): the exact integer L1 sum per
    shift, ``sum / dim`` in float32, the minimum over the shifts (:func:`.tube.apd_blocks`).
    Returns ``at + m``."""
    n_shift, dim = query.shape
    q = query.reshape(n_shift * dim)
    r = block.reshape(block.shape[0] * dim)
    fdim = np.float32(dim)
    for j in range(block.shape[0]):
        best = np.float32(np.inf)
        for k in range(n_shift):
            v = np.float32(_sad(q, k * dim, r, j * dim, dim)) / fdim
            if k == 0 or v < best:
                best = v
        out[at + j] = best
    return at + block.shape[0]


def apd_blocks(query: np.ndarray, blocks: list[np.ndarray]) -> np.ndarray:
    """:func:`tubeloc.match.fmpr.tube.apd_blocks` (the same values), one :func:`apd_into` per
    block."""
    query = np.ascontiguousarray(query, np.uint8)
    m = 0
    for b in blocks:
        m += b.shape[0]
    out = np.empty(m, np.float32)
    at = 0
    for b in blocks:
        if b.shape[0]:
            at = apd_into(query, np.ascontiguousarray(b, np.uint8), out, at)
    return out


# ---- lowres area sampling ---------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def area_descriptors(
    frame: Any,
    row_start: Any,
    row_weights: Any,
    col_lo: int,
    n_read: int,
    col_a: Any,
    col_a1: Any,
    col_b: Any,
    col_b1: Any,
    col_m0: Any,
    col_m1: Any,
    col_den: int,
    shift_row: Any,
    shift_col: Any,
    scale: float,
    patch: int,
    strips: Any,
    prefix: Any,
    out: Any,
) -> None:
    """Area means of a region at several shifts, patch-normalized, into ``out (n_shift,
    out_h · out_w) uint8`` (row-major images): :func:`tubeloc.describe.lowres.
    region_descriptors` on its exact paths, the same bytes.

    Rows: the box row ``y`` at row shift ``r`` (``shift_row[s]`` indexes the distinct row
    shifts) covers frame rows ``row_start[r, y] + t`` with integer weights ``row_weights[r, y,
    t]`` (``den_y ·`` the row's coverage): a weighted strip of frame columns ``col_lo ..
    col_lo + n_read − 1``, summed in float32 — exact, the plan keeps every value below 2²⁴.
    Columns: with the strip's running sum ``P`` (int64), the box from strip column ``a`` to
    ``b`` whose edges lie ``m0 / den_x`` and ``m1 / den_x`` into them weighs ``den_x · (P[b]
    − P[a]) − m0 · s[a] + m1 · s[b]`` (``s[a] = P[a + 1] − P[a]``; ``a1 = a + 1``, ``b1 = b +
    1``, all unsigned: no negative-index handling) = ``den_y · den_x ·`` the box's pixel sum,
    exactly. Times ``scale`` in float64, one rounding to float32 — the numpy path's means —
    then :func:`patch_normalize`'s float32 stretch, round half to even, ``uint8``. ``strips
    (out_h, width) float32`` and ``prefix (out_h, width + 1) int64`` are work arrays (a row
    shift's strips and running sums, shared by its column shifts)."""
    n_shift = shift_row.shape[0]
    oh = row_start.shape[1]
    ow = col_a.shape[1]
    width = strips.shape[1]
    values = np.empty((oh, ow), np.float32)
    for rs in range(row_start.shape[0]):
        used = False
        for s in range(n_shift):
            used = used or shift_row[s] == rs
        if not used:
            continue
        for y in range(oh):
            strip = strips[y]
            for x in range(width):
                strip[x] = 0.0
            r0 = row_start[rs, y]
            for t in range(row_weights.shape[2]):
                w = np.float32(row_weights[rs, y, t])
                if w != 0:
                    _axpy(strip, w, frame[r0 + t, col_lo : col_lo + n_read])
            run = prefix[y]
            acc = np.int64(0)
            run[0] = 0
            for x in range(width):
                acc += np.int64(strip[x])
                run[x + 1] = acc
        for s in range(n_shift):
            if shift_row[s] != rs:
                continue
            cs = shift_col[s]
            a, a1, b, b1 = col_a[cs], col_a1[cs], col_b[cs], col_b1[cs]
            for y in range(oh):
                run = prefix[y]
                line = values[y]
                if col_den == 1:  # whole-pixel boxes: no fractional edge columns
                    for x in range(ow):
                        line[x] = np.float32(np.float64(run[b[x]] - run[a[x]]) * scale)
                    continue
                for x in range(ow):
                    pa = run[a[x]]
                    pb = run[b[x]]
                    total = (
                        col_den * (pb - pa)
                        - col_m0[x] * (run[a1[x]] - pa)
                        + col_m1[x] * (run[b1[x]] - pb)
                    )
                    line[x] = np.float32(np.float64(total) * scale)
            if patch == 8:
                _normalize8(values, out[s].reshape((oh, ow)))
            else:
                _normalize_into(values, patch, out[s].reshape((oh, ow)))


@numba.njit(cache=True, nogil=True, inline="always")
def _axpy(strip: Any, w: Any, line: Any) -> None:
    for x in range(line.shape[0]):  # a bare loop index: vectorized
        strip[x] += w * np.float32(line[x])


@numba.njit(cache=True, nogil=True)
def _normalize_into(values: Any, p: int, out: Any) -> None:
    """:func:`tubeloc.describe.lowres.patch_normalize` of one ``(oh, ow)`` float32 image into
    ``out (oh, ow) uint8``: per patch ``rint((v − min) · (255 / span))`` in float32 (a flat
    patch: 0)."""
    oh, ow = values.shape
    f255 = np.float32(255.0)
    for ty in range(oh // p):
        for tx in range(ow // p):
            tile = values[ty * p : ty * p + p, tx * p : tx * p + p]
            low = tile[0, 0]
            high = low
            for y in range(p):
                for x in range(p):
                    v = tile[y, x]
                    low = min(low, v)
                    high = max(high, v)
            span = high - low
            gain = f255 / span if span > 0 else np.float32(0.0)
            dest = out[ty * p : ty * p + p, tx * p : tx * p + p]
            for y in range(p):
                for x in range(p):
                    v = np.rint((tile[y, x] - low) * gain)
                    dest[y, x] = np.uint8(min(v, f255))


@numba.njit(cache=True, nogil=True)
def _normalize8(values: Any, out: Any) -> None:
    """:func:`_normalize_into` for 8 x 8 patches (FMPR's): constant bounds over contiguous
    row segments of a patch, which LLVM unrolls (the same operations on every value)."""
    oh, ow = values.shape
    f255 = np.float32(255.0)
    magic = np.float32(8388608.0)  # 2**23: adding and subtracting it rounds to an integer
    for ty in range(oh // 8):
        for tx in range(ow // 8):
            c0 = tx * 8
            low = values[ty * 8, c0]
            high = low
            for y in range(ty * 8, ty * 8 + 8):
                seg = values[y, c0 : c0 + 8]
                for x in range(8):
                    v = seg[x]
                    low = min(low, v)
                    high = max(high, v)
            span = high - low
            gain = f255 / span if span > 0 else np.float32(0.0)
            for y in range(ty * 8, ty * 8 + 8):
                seg = values[y, c0 : c0 + 8]
                dest = out[y, c0 : c0 + 8]
                for x in range(8):
                    # round half to even of 0 <= v < 2**23: (v + 2**23) - 2**23 in float32
                    v = ((seg[x] - low) * gain + magic) - magic
                    dest[x] = np.uint8(min(v, f255))


@numba.njit(cache=True, nogil=True)
def strided_sum(frame: Any, step: int) -> tuple[int, int]:
    """``(sum, count)`` of ``frame[::step, ::step]`` (exact; the motion stage's rough mean
    luma is ``sum * (1 / count)``, as ``cv2.mean`` computes it)."""
    total = 0
    count = 0
    for r in range(0, frame.shape[0], step):
        line = frame[r]
        for c in range(0, frame.shape[1], step):
            total += line[c]
            count += 1
    return total, count


@numba.njit(cache=True, nogil=True)
def strided_sum4(words: Any, n_rows: int) -> int:
    """``frame[::4, ::4].sum()`` of a frame whose rows are read as little-endian 32-bit words
    (``words (h, w / 4) uint32``): the low byte of every word of every 4th row."""
    total = 0
    for r in range(0, n_rows, 4):
        line = words[r]
        for c in range(line.shape[0]):
            total += line[c] & 0xFF
    return total


# ---- the belief -------------------------------------------------------------------------------


@numba.njit(cache=True, nogil=True)
def _predict_sums(mixed: Any, belief: Any, pv: Any, marginal: Any) -> tuple[float, float]:
    """``mixed.sum(axis=1)`` into ``pv`` and ``belief.sum(axis=0)`` into ``marginal``:
    ``(pv.sum(), marginal.sum())`` (the two totals ``predict`` and ``expected_row`` use)."""
    _sums_into(mixed, belief, pv, marginal)
    return _pairwise(pv, 0, pv.size, 1), _pairwise(marginal, 0, marginal.size, 1)


@numba.njit(cache=True, nogil=True)
def _predict_move(
    mixed: Any,
    floor: Any,
    frac: Any,
    keep: Any,
    lo: int,
    new_lo: int,
    n_ref: int,
    wall: bool,
    total: float,
    pv: Any,
    marginal: Any,
) -> tuple[Any, float, float, int]:
    """The band shift of :meth:`SequenceBelief.predict` after the speed transition: every
    row moves by its speed (``keep · row[c − floor − shift] + frac · row[c − floor − shift −
    1]``, zero outside the band), the mass past the map's last row stays on it (``wall``) or
    leaves (its share of ``total`` is returned, NaN when none crossed: the caller books it,
    :meth:`SequenceBelief._past_end`), the result normalized. Returns ``(belief, share, pv
    total, argmax of the marginal)`` with the read-outs of the new belief in ``pv`` and
    ``marginal``."""
    n_v, width = mixed.shape
    shift = new_lo - lo
    moved = np.empty((n_v, width))
    for i in range(n_v):
        base = shift - floor[i]
        k = keep[i]
        f = frac[i]
        for c in range(width):
            a = c + base
            g0 = mixed[i, a] if 0 <= a < width else 0.0
            g1 = mixed[i, a - 1] if 0 <= a - 1 < width else 0.0
            moved[i, c] = k * g0 + f * g1
    share = np.nan
    if new_lo + width >= n_ref:
        last = n_ref - 1
        beyond = np.empty(n_v)
        over = np.empty(width)
        for i in range(n_v):
            k = 1.0 - frac[i]
            f = frac[i]
            for c in range(width):
                dest = lo + c + floor[i]
                b0 = 1.0 if dest > last else 0.0
                b1 = 1.0 if dest + 1 > last else 0.0
                over[c] = mixed[i, c] * (k * b0 + f * b1)
            beyond[i] = _pairwise(over, 0, width, 1)
        if wall:
            for i in range(n_v):
                moved[i, last - new_lo] += beyond[i]
        else:
            share = _pairwise(beyond, 0, n_v, 1) / total
    flat = moved.reshape(n_v * width)
    norm = _pairwise(flat, 0, n_v * width, 1)
    if norm > 0:
        for i in range(n_v * width):
            flat[i] /= norm
    pv_total, best = _readouts(moved, pv, marginal)
    return moved, share, pv_total, best


@numba.njit(cache=True, nogil=True)
def _median_sorted(d: Any) -> float:
    n = d.shape[0]
    half = n // 2
    return d[half] if n % 2 else 0.5 * (d[half - 1] + d[half])


@numba.njit(cache=True, nogil=True)
def _robust_scale(values: Any) -> tuple[float, float]:
    """:func:`tubeloc.match.fmpr.belief.robust_scale` (median, 1.4826 · MAD; the standard
    deviation, then 1, where the MAD is 0)."""
    d = np.sort(values.astype(np.float64))
    med = _median_sorted(d)
    dev = np.abs(d - med)
    dev.sort()
    mad = 1.4826 * _median_sorted(dev)
    if not mad > 1e-9:
        n = d.shape[0]
        mean = _pairwise(d, 0, n, 1) / n
        sq = np.empty(n)
        for i in range(n):
            x = d[i] - mean
            sq[i] = x * x
        mad = math.sqrt(_pairwise(sq, 0, n, 1) / n)
    if not mad > 1e-9:
        mad = 1.0
    return med, mad


@numba.njit(cache=True, nogil=True)
def _null_evidence(sample: Any, med: float, spread: float, coef: float) -> float:
    """:func:`tubeloc.match.fmpr.belief.null_evidence` (``coef = −beta``)."""
    n = sample.shape[0]
    ll = np.empty(n)
    for i in range(n):
        ll[i] = (np.float64(sample[i]) - med) / spread * coef
    top = ll.max()
    for i in range(n):
        ll[i] = math.exp(ll[i] - top)
    return math.log(_pairwise(ll, 0, n, 1) / n) + top


@numba.njit(cache=True, nogil=True)
def _observe(
    belief: Any,
    window: Any,
    sample: Any,
    have_common: bool,
    med: float,
    spread: float,
    null: float,
    do_evidence: bool,
    evidence_coef: float,
    band_scale: bool,
    update_coef: float,
    offset: Any,
    use_offset: bool,
    slow: Any,
    factor: float,
    pv: Any,
    marginal: Any,
) -> tuple[Any, float, float, float, float, float, int, bool]:
    """One frame's evidence, in the order of ``FmprMatcher._track_belief``: the common scale
    of the sample rows and the chance level (:func:`_robust_scale`, :func:`_null_evidence`;
    given instead when ``have_common``), the predictive evidence of the band's distances
    ``window`` (``evidence_coef = −beta``; skipped unless ``do_evidence`` — a held frame), the
    update
    (``update_coef = −beta · weight``, z-scores against the band's own scale or the common
    one, minus ``offset``), then the moving-frame factor on the speeds marked ``slow``.

    Returns ``(belief, evidence, med, spread, null, pv total, argmax of the marginal,
    updated)`` (``evidence`` = predictive − null; the belief is a new array when updated, the
    prior when the update underflowed) with the read-outs in ``pv`` and ``marginal``."""
    n_v, width = belief.shape
    size = n_v * width
    if not have_common:
        med, spread = _robust_scale(sample)
        null = _null_evidence(sample, med, spread, evidence_coef)
    flat = belief.reshape(size)
    evidence = 0.0
    ll = np.empty(width)
    work = np.empty(size)
    work2 = work.reshape((n_v, width))
    if do_evidence:
        for j in range(width):
            ll[j] = (np.float64(window[j]) - med) / spread * evidence_coef
        top = ll.max()
        for j in range(width):
            ll[j] = math.exp(ll[j] - top)
        _scale_rows(belief, ll, work2)
        total = _pairwise(work, 0, size, 1)
        evidence = (math.log(total) + top if total > 0 else -math.inf) - null
    # the update
    z = window.astype(np.float64)
    if band_scale:
        zmed, zspread = _robust_scale(z)
    else:
        zmed, zspread = med, spread
    for j in range(width):
        z[j] = (z[j] - zmed) / zspread
    if use_offset:
        for j in range(width):
            z[j] = z[j] - offset[j]
    for j in range(width):
        z[j] = z[j] * update_coef
    top = z.max()
    for j in range(width):
        z[j] = math.exp(z[j] - top)
    _scale_rows(belief, z, work2)
    total = _pairwise(work, 0, size, 1)
    updated = total > 0 and math.isfinite(total)
    if updated:
        for i in range(size):
            work[i] /= total
        flat = work
    # the moving-frame factor (observe_moving)
    some = False
    for i in range(n_v):
        some = some or slow[i]
    if some and factor != 1.0:
        if not updated:  # the prior is the caller's array: scale a copy
            work[:] = flat
            flat = work
            updated = True
        rows = flat.reshape((n_v, width))
        for i in range(n_v):
            if slow[i]:
                row = rows[i]
                for j in range(width):
                    row[j] *= factor
        norm = _pairwise(flat, 0, size, 1)
        if norm > 0:
            for i in range(size):
                flat[i] /= norm
    out = flat.reshape((n_v, width))
    pv_total, best = _readouts(out, pv, marginal)
    return out, evidence, med, spread, null, pv_total, best, updated


@numba.njit(cache=True, nogil=True)
def _scale_rows(belief: Any, factors: Any, out: Any) -> None:
    """``out = belief * factors[None, :]`` (row slices: bare loop indices, vectorized)."""
    for i in range(belief.shape[0]):
        row = belief[i]
        dest = out[i]
        for j in range(row.shape[0]):
            dest[j] = row[j] * factors[j]


@numba.njit(cache=True, nogil=True)
def _transition(
    v: Any, reversion: float, typical: float, drift: float, tail: float, tail_drift: float,
    mixing: float,
) -> Any:  # fmt: skip
    """:meth:`SequenceBelief._transition` for one mode: ``(n_v, n_v)`` transposed."""
    n = v.shape[0]
    diff = np.empty((n, n))
    for i in range(n):
        target = v[i] + reversion * (typical - v[i])
        for j in range(n):
            diff[i, j] = target - v[j]
    trans = _gauss(diff, drift)
    if tail > 0:
        wide = _gauss(diff, tail_drift)
        for i in range(n):
            for j in range(n):
                trans[i, j] = (1.0 - tail) * trans[i, j] + tail * wide[i, j]
    spread = mixing / n
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[j, i] = (1.0 - mixing) * trans[i, j] + spread
    return out


@numba.njit(cache=True, nogil=True)
def _gauss(diff: Any, sd: float) -> Any:
    n = diff.shape[0]
    g = np.empty((n, n))
    flat = g.reshape(n * n)
    for i in range(n):
        for j in range(n):
            x = diff[i, j] / sd
            g[i, j] = math.exp(x * x * -0.5)
    for i in range(n):
        norm = _pairwise(flat, i * n, n, 1)
        norm = max(norm, 1e-300) if norm == norm else norm
        for j in range(n):
            g[i, j] = g[i, j] / norm
    return g


class CompiledBelief(SequenceBelief):
    """:class:`SequenceBelief` with its per-frame work in compiled kernels (the same bits).

    The read-outs of the current belief (its speed sums, position marginal and the marginal's
    argmax) are computed by the kernel that made it and kept with it (``_read`` holds the
    array they belong to: any other belief array recomputes them); ``map_row``, ``answer``,
    ``mass_near``, ``confidence`` and ``velocity`` read them."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        n_v = self.velocities.size
        if n_v * self.width > PAIRWISE_MAX:
            raise ValueError(
                f"a belief of {n_v} x {self.width} states is beyond the compiled kernels "
                f"({PAIRWISE_MAX}); set fmpr.kernels=numpy"
            )
        self._floor64 = self._floor.astype(np.int64)
        self._no_slow = np.zeros(n_v, np.bool_)
        self._frac1 = np.ascontiguousarray(self._frac[:, 0])
        self._keep1 = np.ascontiguousarray(self._keep[:, 0])
        self._pv = np.empty(n_v)
        self._marg = np.empty(self.width)
        self._read: tuple[np.ndarray, np.ndarray, np.ndarray, float, int] | None = None
        self._no_offset = np.zeros(self.width)

    # ---- read-outs ---------------------------------------------------------------------------
    def _keep_read(self, belief: np.ndarray, pv_total: float, best: int) -> None:
        # the kernels wrote pv / marginal into the shared buffers: copy them to this belief
        self._read = (belief, self._pv.copy(), self._marg.copy(), pv_total, best)

    def _readout(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
        read = self._read
        if read is None or read[0] is not self.belief:
            belief = np.ascontiguousarray(self.belief, np.float64)
            pv_total, best = _readouts(belief, self._pv, self._marg)
            self._keep_read(self.belief, pv_total, int(best))
            read = self._read
            assert read is not None
        return read

    def marginal(self) -> np.ndarray:
        return self._readout()[2]

    def map_row(self) -> int:
        return self.lo + self._readout()[4]

    def velocity(self) -> float:
        _, pv, _, total, _ = self._readout()
        return float(pv @ self.velocities / total) if total > 0 else float("nan")

    # ---- the frame -----------------------------------------------------------------------------
    def _transition(self, typical: float) -> np.ndarray:
        if self.modes != 1:
            return super()._transition(typical)
        self._trans_for = typical
        return _transition(
            self.speeds, float(self.reversion), float(typical), float(self._drift),
            float(self._tail_weight), float(self._tail_drift), float(self._mixing),
        )  # fmt: skip

    def predict(self) -> None:
        mixed = self._trans_t @ self.belief
        pv, marg = self._pv, self._marg
        total, m_total = _predict_sums(mixed, self.belief, pv, marg)
        if not total > 0:
            return
        advance = float(pv @ self.velocities) / total
        if m_total > 0:
            expected = float(self.lo + (marg @ self._columns) / m_total)
        else:
            expected = float(self.lo + self.width // 2)
        new_lo = self._place(expected + advance)
        if abs(new_lo - self.lo) >= 2 * self.width:  # a jump beyond the band: nothing kept
            self.belief = np.zeros_like(mixed)
            self.lo = new_lo
            return
        belief, share, pv_total, best = _predict_move(
            mixed, self._floor64, self._frac1, self._keep1, self.lo, new_lo, self.n_ref,
            self.end == "wall", total, pv, marg,
        )  # fmt: skip
        if share == share:  # some mass crossed the map's end
            self._past_end(share)
        self.belief, self.lo = belief, new_lo
        self._keep_read(belief, pv_total, int(best))

    def _slow(self, floor: float, factor: float) -> np.ndarray | None:
        if floor <= 0 or factor >= 1:
            return None
        return self.velocities < floor * self.typical

    def observe_frame(
        self,
        window: np.ndarray,
        common: tuple[float, float],
        null: float,
        band_scale: bool,
        offset: np.ndarray | None,
        floor: float,
        factor: float,
    ) -> float:
        evidence = self._observe(window, None, common, null, band_scale, offset, floor, factor)
        self.observe_route(evidence)
        self.observe_speed()
        return evidence

    def observe_sampled(
        self,
        window: np.ndarray,
        sample: np.ndarray,
        band_scale: bool,
        offset: np.ndarray | None,
        floor: float,
        factor: float,
    ) -> tuple[float, tuple[float, float], float]:
        out: list[Any] = []
        evidence = self._observe(window, sample, None, 0.0, band_scale, offset, floor, factor, out)
        self.observe_route(evidence)
        self.observe_speed()
        return evidence, out[0], out[1]

    def _observe(
        self,
        window: np.ndarray,
        sample: np.ndarray | None,
        common: tuple[float, float] | None,
        null: float,
        band_scale: bool,
        offset: np.ndarray | None,
        floor: float,
        factor: float,
        scale_out: list[Any] | None = None,
        evidence: bool = True,
        weight: float = 1.0,
    ) -> float:
        if window.shape != (self.width,):
            raise ValueError(f"expected {self.width} distances (the band), got {window.shape}")
        slow = self._slow(floor, factor)
        have = common is not None
        med, spread = common if common is not None else (0.0, 1.0)
        belief, value, med, spread, null, pv_total, best, updated = _observe(
            np.ascontiguousarray(self.belief, np.float64),
            np.ascontiguousarray(window, np.float32),
            np.ascontiguousarray(window if sample is None else sample, np.float32),
            have, float(med), float(spread), float(null), evidence, -self.beta, band_scale,
            -(self.beta * weight),
            self._no_offset if offset is None else np.ascontiguousarray(offset, np.float64),
            offset is not None,
            self._no_slow if slow is None else slow,
            1.0 if slow is None else float(factor),
            self._pv, self._marg,
        )  # fmt: skip
        if updated:
            self.belief = belief
        self._keep_read(self.belief, pv_total, int(best))
        if scale_out is not None:
            scale_out.extend([(med, spread), null])
        return float(value)

    def update(
        self,
        distances: np.ndarray,
        scale: tuple[float, float] | None = None,
        weight: float = 1.0,
        offset: np.ndarray | None = None,
    ) -> None:
        d = np.asarray(distances)
        if d.shape != (self.width,) or d.dtype != np.float32:
            super().update(distances, scale, weight, offset)
            return
        self._observe(d, None, scale if scale is not None else (0.0, 1.0), 0.0, scale is None,
                      offset, 0.0, 1.0, evidence=False, weight=weight)  # fmt: skip

    # the parent's in-place changes (and new arrays) drop the kept read-outs
    def observe_moving(self, floor: float, factor: float) -> None:
        super().observe_moving(floor, factor)
        self._read = None

    def seed(self, row: float, velocity: float, velocity_sd: float, row_sd: float = 1.0) -> None:
        super().seed(row, velocity, velocity_sd, row_sd)
        self._read = None

    def reseed_row(self, row: float, row_sd: float = 1.0) -> None:
        super().reseed_row(row, row_sd)
        self._read = None
