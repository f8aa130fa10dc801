"""Counter-based random streams: Philox4x32-10 and ziggurat normals (compiled).

Philox4x32-10 (Salmon et al., SC'11; Random123) maps a 128-bit counter and a
64-bit key to 128 random bits, and is a bijection of the counter for a fixed
key. The key is the run's ``seed``; the counter names the numbers:

* words 0, 1: the step (64 bits);
* word 2: the stream, one per body (a sweep point, 32 bits);
* word 3: the replica (high 16 bits) and the block within the step (low 16
  bits): blocks 0–2 hold the step's 12 normals (slot j is word j % 4 of
  block j // 4), blocks ``FALLBACK | slot << 8 | attempt`` the extra
  uniforms of a slot whose ziggurat draw was rejected.

So a number is a pure function of (seed, stream, replica, step, slot): the
same however bodies are split over threads, processes or Dask workers, and
two streams never share a number.

Normals: the ziggurat of Marsaglia & Tsang (2000), 128 layers; the layer
comes from the low 7 bits of a word and the value from its upper 25, so the
two are independent (the original method takes both from the same bits).
About 1.1 % of draws need the wedge or tail test.
"""

from __future__ import annotations

import math

import numpy as np

from ._compiled import inline_kernel, kernel, uncounted_kernel
from .layout import REPLICA_LIMIT, STREAM_LIMIT

_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_MASK = np.uint64(0xFFFFFFFF)
_SHIFT = np.uint64(32)
_INV_2_32 = 1.0 / 4294967296.0
#: normals of one step: 3 Philox blocks
SLOTS_PER_STEP = 12
if SLOTS_PER_STEP % 4:   # lane_normals draws the slots four at a time (one Philox block each)
    raise ImportError("SLOTS_PER_STEP must be a multiple of 4")
#: word 3's flag of a rejected slot's extra uniforms
FALLBACK = 0x8000


@inline_kernel
def philox(c0, c1, c2, c3, k0, k1):  # pragma: no cover - compiled
    """Philox4x32-10 of counter (c0..c3) and key (k0, k1), each a uint64 holding 32 bits."""
    for r in range(10):
        if r > 0:
            k0 = (k0 + _W0) & _MASK
            k1 = (k1 + _W1) & _MASK
        p0 = _M0 * c0
        p1 = _M1 * c2
        c0, c1, c2, c3 = (p1 >> _SHIFT) ^ c1 ^ k0, p1 & _MASK, (p0 >> _SHIFT) ^ c3 ^ k1, p0 & _MASK
    return c0, c1, c2, c3


@kernel
def philox_block(counter: np.ndarray, key: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
    """The 4 words of Philox4x32-10 at a counter (4 uint32 in uint64) under a key (2): known-answer tests."""
    out = np.empty(4, np.uint64)
    out[0], out[1], out[2], out[3] = philox(counter[0], counter[1], counter[2], counter[3], key[0], key[1])
    return out


def _ziggurat_tables(layers: int = 128) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marsaglia & Tsang's tables for 25-bit signed draws: thresholds k, widths w, densities f."""
    scale = 2.0**24
    edge = 3.442619855899                 # the base strip's right end R
    area = 9.91256303526217e-3            # area of each layer
    k = np.zeros(layers, np.int64)
    w = np.zeros(layers)
    f = np.zeros(layers)
    q = area / math.exp(-0.5 * edge * edge)
    k[0] = int(edge / q * scale)
    w[0] = q / scale
    w[layers - 1] = edge / scale
    f[0] = 1.0
    f[layers - 1] = math.exp(-0.5 * edge * edge)
    x, previous = edge, edge
    for i in range(layers - 2, 0, -1):
        x = math.sqrt(-2.0 * math.log(area / x + math.exp(-0.5 * x * x)))
        k[i + 1] = int(x / previous * scale)
        previous = x
        f[i] = math.exp(-0.5 * x * x)
        w[i] = x / scale
    return k, w, f


ZIGGURAT_K, ZIGGURAT_W, ZIGGURAT_F = _ziggurat_tables()
ZIGGURAT_R = 3.442619855899
_HALF, _FULL = np.int64(2**31), np.int64(2**32)


@inline_kernel
def _uniform(word):  # pragma: no cover - compiled
    """A uniform in (0, 1) from 32 bits."""
    return (np.float64(word) + 0.5) * _INV_2_32


@inline_kernel
def _signed(word):  # pragma: no cover - compiled
    w = np.int64(word)
    return w - _FULL if w >= _HALF else w


@kernel
def _rejected(value, layer, key0, key1, c0, c1, stream, high, slot):  # pragma: no cover - compiled
    """The normal of a slot whose first draw fell outside the rectangles (wedge or tail).

    Each attempt takes one Philox block of the slot's own (attempt-numbered)
    counters: the tail beyond R by Marsaglia's method (retried in the tail), a
    wedge by its density test; a rejected wedge draws afresh from the block.
    """
    attempt = 0
    while True:
        a0, a1, a2, a3 = philox(c0, c1, stream, high | np.uint64(FALLBACK | (slot << 8) | (attempt & 255)),
                                key0, key1)
        attempt += 1
        if layer == 0:
            for u, v in ((a0, a1), (a2, a3)):
                x = -math.log(_uniform(u)) / ZIGGURAT_R
                if -2.0 * math.log(_uniform(v)) >= x * x:
                    return ZIGGURAT_R + x if value > 0 else -ZIGGURAT_R - x
            continue
        x = value * ZIGGURAT_W[layer]
        if ZIGGURAT_F[layer] + _uniform(a0) * (ZIGGURAT_F[layer - 1] - ZIGGURAT_F[layer]) < math.exp(-0.5 * x * x):
            return x
        value = _signed(a2) >> 7
        layer = np.int64(a3) & 127
        if abs(value) < ZIGGURAT_K[layer]:
            return value * ZIGGURAT_W[layer]


@inline_kernel
def _rectangle(word):  # pragma: no cover - compiled
    """(value, layer, inside) of the ziggurat draw of a word: inside its layer's rectangle (98.9 % of draws),
    the normal is value·W[layer]; else _rejected completes it."""
    w = _signed(word)
    layer = w & 127
    value = w >> 7
    return value, layer, abs(value) < ZIGGURAT_K[layer]


@inline_kernel
def _normal(word, key0, key1, c0, c1, stream, high, slot):  # pragma: no cover - compiled
    value, layer, inside = _rectangle(word)
    if inside:
        return value * ZIGGURAT_W[layer]
    return _rejected(value, layer, key0, key1, c0, c1, stream, high, slot)


@inline_kernel
def _counter(keys, S, lane, step):  # pragma: no cover - compiled
    """(key0, key1, stream, high, c0, c1) of a step: Philox's key and counter words. ``keys`` holds lane
    ``lane``'s stream key (seed low 32 bits, seed high 32 bits, stream, replica; uint64) at keys[w·S + lane]
    (S = 1: a stream key). Every word holds 32 bits (stream_key_rows): the masks change no value and tell
    LLVM that the Philox products are 32 × 32 bits (packed vpmuludq across lanes)."""
    s = np.uint64(step)
    return (keys[lane] & _MASK, keys[S + lane] & _MASK, keys[2 * S + lane] & _MASK,
            (keys[3 * S + lane] << np.uint64(16)) & _MASK, s & _MASK, s >> _SHIFT)


@inline_kernel
def normals(stream_key, step, first, count, out):  # pragma: no cover - compiled
    """Standard normals of slots first … first + count − 1 of ``step`` into out[first:first + count].

    ``stream_key`` is (seed low 32 bits, seed high 32 bits, stream, replica) as uint64. A
    slot's number does not depend on which other slots are drawn.
    """
    key0, key1, stream, high, c0, c1 = _counter(stream_key, 1, 0, step)
    last = first + count
    block = first // 4
    while 4 * block < last:
        x0, x1, x2, x3 = philox(c0, c1, stream, high | np.uint64(block), key0, key1)
        j = 4 * block
        if first <= j < last:
            out[j] = _normal(x0, key0, key1, c0, c1, stream, high, j)
        if first <= j + 1 < last:
            out[j + 1] = _normal(x1, key0, key1, c0, c1, stream, high, j + 1)
        if first <= j + 2 < last:
            out[j + 2] = _normal(x2, key0, key1, c0, c1, stream, high, j + 2)
        if first <= j + 3 < last:
            out[j + 3] = _normal(x3, key0, key1, c0, c1, stream, high, j + 3)
        block += 1


@inline_kernel
def _lane_draw(out, pending, S, lane, slot, word, first, last):  # pragma: no cover - compiled
    """Slot ``slot`` of lane ``lane`` from its word if first ≤ slot < last: the rectangle's normal, and
    pending = 1 if the draw fell outside it (branch-free: the loop over lanes stays vectorized)."""
    value, layer, inside = _rectangle(word)
    wanted = first <= slot and slot < last
    m = slot * S + lane
    out[m] = value * ZIGGURAT_W[layer] if wanted else out[m]
    pending[m] = 1.0 if wanted and not inside else 0.0


@uncounted_kernel
def lane_normals(tag, L, keys, steps, first, last, out, pending):  # pragma: no cover - compiled
    """:func:`normals` of every lane l < L across the lanes: slots first[l] ≤ j < last[l] of step steps[l] of
    the stream keys[w·S + l] into out[j·S + l] (S = len(tag); L the runtime trip count, as rhs_lanes), the
    Philox blocks and the rectangles vectorized; a draw outside its rectangle (1.1 %) sets pending[j·S + l]
    and is completed by :func:`slot_normal` (scalar). A lane's numbers do not depend on its neighbours."""
    S = len(tag)
    for block in range(SLOTS_PER_STEP // 4):
        for lane in range(L):
            key0, key1, stream, high, c0, c1 = _counter(keys, S, lane, steps[lane])
            x0, x1, x2, x3 = philox(c0, c1, stream, high | np.uint64(block), key0, key1)
            lo, hi = first[lane], last[lane]
            _lane_draw(out, pending, S, lane, 4 * block, x0, lo, hi)
            _lane_draw(out, pending, S, lane, 4 * block + 1, x1, lo, hi)
            _lane_draw(out, pending, S, lane, 4 * block + 2, x2, lo, hi)
            _lane_draw(out, pending, S, lane, 4 * block + 3, x3, lo, hi)


@kernel
def slot_normal(keys, S, lane, step, slot):  # pragma: no cover - compiled
    """The normal of one slot of a step (lane ``lane`` of keys[w·S + lane]): what :func:`normals` draws there."""
    key0, key1, stream, high, c0, c1 = _counter(keys, S, lane, step)
    words = philox(c0, c1, stream, high | np.uint64(slot // 4), key0, key1)
    return _normal(words[slot % 4], key0, key1, c0, c1, stream, high, slot)


@kernel
def normal_table(stream_key, step0, steps, count):  # pragma: no cover - compiled
    """The first ``count`` normals of each of ``steps`` steps from ``step0``: (steps, count)."""
    out = np.empty((steps, SLOTS_PER_STEP))
    for i in range(steps):
        normals(stream_key, step0 + i, 0, count, out[i])
    return out[:, :count].copy()


def stream_key(seed: int, stream: int = 0, replica: int = 0) -> np.ndarray:
    """The (seed, stream, replica) words the kernels take: uint64 (4,)."""
    return stream_key_rows(seed, np.array([stream]), np.array([replica]))[0]


def stream_key_rows(seed: int, streams: np.ndarray, replicas: np.ndarray) -> np.ndarray:
    """The keys (n, 4) of n streams (and replicas, one each or one for all) of one seed."""
    if not 0 <= int(seed) < 2**64:
        raise ValueError(f"seed {seed!r} outside [0, 2^64)")
    streams, replicas = np.broadcast_arrays(np.asarray(streams), np.asarray(replicas))
    if streams.size and (streams.min() < 0 or streams.max() >= STREAM_LIMIT or replicas.min() < 0
                         or replicas.max() >= REPLICA_LIMIT):
        raise ValueError(f"stream {streams!r} / replica {replicas!r} outside [0, 2^32) / [0, 2^16)")
    seed = int(seed)
    keys = np.empty((streams.size, 4), dtype=np.uint64)
    keys[:, 0], keys[:, 1] = seed & 0xFFFFFFFF, seed >> 32
    keys[:, 2], keys[:, 3] = streams.ravel(), replicas.ravel()
    return keys
