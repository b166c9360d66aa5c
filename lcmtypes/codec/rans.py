"""The codec's entropy coder: interleaved rANS in numpy (no compiled dependency, so the robot
installs from wheels anywhere numpy does — e.g. linux aarch64).

Symbols are coded under static integer frequency tables (15-bit precision, `quantise`), one
table per call: the adaptive models of entropy.py give each chunk of symbols its own table, so
the coder itself is static. A stream's symbols, in the order the decoder asks for them, are
laid out row-major over `L` lanes (symbol k → lane k mod L); each lane is an ordinary rANS
coder (32-bit state in [2**16, 2**32), 16-bit renormalisation), and one numpy call advances
all lanes of a row, so the Python-level cost is per row, not per symbol.

A lane costs its initial state (a wasted 2**16) and its final state. The initial states carry
payload instead ("bits back"): the last symbols of the stream, the tail, are coded first by a
scalar rANS coder, and its output words become the lanes' initial states (2**16 + word); the
decoder gets them back when its lanes finish, then decodes the tail. The final states are
bit-packed as a 4-bit exponent and their low bits (≈ log2 x + 3.5 bits instead of 32). So a
lane wastes ≈ 0.5 byte and the encoder uses one lane per ~`LANE_BYTES` bytes of output;
streams under ~`MIN_LANES` lanes are coded by the scalar coder alone (a plain Python loop).

Stream layout (little-endian). Scalar only: byte 0, u32 state, u16 words (reading order).
Lanes: varint L ≥ 1, varint n_main (symbols in the lanes), varint absorbed (tail words carried
by lane initial states, ≤ L), varint n_lane_words, u32 tail state, the packed lane states
(L × 4 exponent bits, then the low bits, byte-padded), n_lane_words × u16 lane words (decode
order), the tail's remaining u16 words. Decoders check every count against the bytes present,
state ranges, that lanes end on 2**16 + one word, and (`finish`) that the stream was consumed
exactly and the coders ended on their initial states — corrupt input is a CodecError.

Where numba is importable (the edge), the decoder runs its lane and tail loops in numba kernels
(`_rans_numba`, loaded lazily: the robot, which only encodes, never imports numba) with the
same int64 arithmetic, so the symbols and errors are identical (tests/lcmtypes/
test_codec_rans_numba.py); `Decoder(buf, kernel=False)` forces the numpy path.
"""

from __future__ import annotations

import bisect
import contextlib
import functools
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import numpy as np
import numpy.typing as npt

from lcmtypes.errors import CodecError

PROB_BITS = 15
M = 1 << PROB_BITS
LOW = 1 << 16  # states at symbol boundaries are in [LOW, LOW << 16)
HIGH = LOW << 16
LANE_BYTES = 48  # ≈ output bytes per lane (a lane wastes ≈ 0.5 byte: ~1 %)
MAX_LANES = 2048
SMALL_DECODE = 12  # lane decodes of at most this many symbols run in plain Python
MIN_LANES = 16  # below this, numpy rows (~4 µs each) are no faster than a Python loop
MAX_ALPHABET = 4096
RAW_BITS = 12  # raw values go in pieces of at most this many bits

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
_MASK = np.int64(M - 1)
_LOG2 = np.log2(np.maximum(np.arange(M + 1, dtype=np.float64), 1.0))  # for the size estimate
_LOG2P = np.log2(np.maximum(np.arange(M + 1, dtype=np.float64), 1.0) / float(M))  # log2(f / M)


def quantise(probs: F64) -> I64:
    """Integer frequencies summing to M, each ≥ 1, from unnormalised probabilities (last axis).

    Deterministic given the same float inputs: elementwise IEEE operations, a sequential
    cumulative sum and integer corrections only (both sides must get identical tables)."""
    p = np.asarray(probs, dtype=np.float64)
    a = p.shape[-1]
    if not 1 <= a <= MAX_ALPHABET:
        raise CodecError(f"alphabet of {a} symbols outside 1..{MAX_ALPHABET}")
    total = np.cumsum(p, axis=-1)[..., -1:]
    f = np.maximum(np.rint(p * (M / total)), 1.0).astype(np.int64)
    rows = f.reshape(-1, a)
    top = np.argmax(rows, axis=1)
    idx = np.arange(rows.shape[0])
    rows[idx, top] += M - rows.sum(axis=1)
    bad = rows[idx, top] < 1
    if bad.any():  # rounding overshot on a flat table: floor, then top up the largest
        fl = np.floor(p.reshape(-1, a)[bad] * ((M - a) / total.reshape(-1, 1)[bad])) + 1
        fl = fl.astype(np.int64)
        fl[np.arange(fl.shape[0]), np.argmax(fl, axis=1)] += M - fl.sum(axis=1)
        rows[bad] = fl
    return f


def quantise_one(probs: F64) -> I64:
    """`quantise` of one table (the decoder's per-chunk call) in fewer numpy calls; the same
    operations in the same order, so the same frequencies (tests check both agree)."""
    p = np.asarray(probs, dtype=np.float64)
    if not 1 <= p.shape[0] <= MAX_ALPHABET:
        raise CodecError(f"alphabet of {p.shape[0]} symbols outside 1..{MAX_ALPHABET}")
    f = np.rint(p * (M / np.cumsum(p)[-1:]))
    np.maximum(f, 1.0, out=f)
    fi = f.astype(np.int64)
    top = int(fi.argmax())
    fi[top] += M - int(fi.sum())
    if fi[top] < 1:
        fi = quantise(p[None, :]).reshape(-1)
    return fi


def _cum(f: I64) -> I64:
    c = np.zeros((*f.shape[:-1], f.shape[-1] + 1), dtype=np.int64)
    np.cumsum(f, axis=-1, out=c[..., 1:])
    return c


def _varint(v: int) -> bytes:
    out = bytearray()
    while True:
        b = v & 0x7F
        v >>= 7
        out.append(b | (0x80 if v else 0))
        if not v:
            return bytes(out)


class Encoder:
    """Collects symbols (with their tables) in decode order; `finish` codes them all."""

    def __init__(self) -> None:
        # decode-order parts: (alphabet, probs (k, alphabet), symbols, k chunk lengths) for
        # table chunks, (0, f, c, None) for raw bits
        self._parts: list[tuple[int, Any, Any, tuple[int, ...] | None]] = []
        self._n = 0

    def encode(self, symbols: npt.NDArray[np.integer], probs: F64) -> None:
        """Symbols 0..len(probs)-1 under the (unnormalised) probabilities `probs`; `symbols`
        must not be modified afterwards (`probs` is copied: callers update counts in place)."""
        if symbols.shape[0] == 0:
            return
        p = np.array(probs, np.float64)
        self.encode_chunks(symbols, p.reshape(1, -1), (symbols.shape[0],))

    def encode_chunks(
        self,
        symbols: npt.NDArray[np.integer],
        probs: F64,
        lens: tuple[int, ...],
        *,
        check: bool = True,
    ) -> None:
        """Consecutive chunks of `symbols` (lengths `lens`, each ≥ 1, summing to the symbol
        count), chunk j under the probabilities `probs[j]` — the same stream as one `encode`
        call per chunk. Neither array may be modified afterwards (no copies are made).
        check=False: the caller has checked that every symbol is inside the alphabet."""
        if probs.ndim != 2 or probs.shape[0] != len(lens) or sum(lens) != symbols.shape[0]:
            raise CodecError("encode_chunks: chunk lengths do not match symbols and tables")
        if symbols.shape[0] == 0:
            return
        if check and (int(symbols.min()) < 0 or int(symbols.max()) >= probs.shape[1]):
            raise CodecError(f"symbol outside its alphabet of {probs.shape[1]}")
        self._parts.append((probs.shape[1], probs, symbols, lens))
        self._n += symbols.shape[0]

    def encode_bits(self, values: I64, nbits: I64) -> None:
        """Raw values, value i in nbits[i] ≤ RAW_BITS bits (uniform)."""
        if values.shape[0] == 0:
            return
        shift = PROB_BITS - nbits.astype(np.int64)
        f = np.left_shift(1, shift).astype(np.int64)
        self._parts.append((0, f, values.astype(np.int64) << shift, None))
        self._n += values.shape[0]

    def _per_symbol(self, size: int, quantised: dict[int, I64]) -> tuple[F64, F64]:
        """Each symbol's (f, c) in decode order, in arrays of `size` ≥ the symbol count
        (float64, exact small integers): every table (and raw field) goes into one flat array,
        and one `take` per array looks all symbols up (their index: the chunk's table offset
        repeated over the chunk, plus the symbol; `encode_chunks` checked the symbols)."""
        flat_f: list[F64] = []
        flat_c: list[F64] = []
        base: dict[int, int] = {}
        pos = 0
        for a, fq in quantised.items():
            base[a] = pos
            flat_f.append(fq.astype(np.float64).ravel())
            flat_c.append(_cum(fq)[:, :-1].astype(np.float64).ravel())
            pos += fq.size
        rows = dict.fromkeys(quantised, 0)
        offs: list[int] = []  # per chunk: where its table starts in the flat arrays
        clen: list[int] = []
        syms: list[npt.NDArray[Any]] = []
        for a, p, s, lens in self._parts:
            if lens is None:  # raw bits: their own (f, c) values, looked up by position
                n = p.shape[0]
                flat_f.append(p.astype(np.float64))
                flat_c.append(s.astype(np.float64))
                offs.append(pos)
                clen.append(n)
                syms.append(np.arange(n))
                pos += n
                continue
            r0, k = rows[a], len(lens)
            rows[a] = r0 + k
            start = base[a] + r0 * a
            offs.extend(range(start, start + k * a, a))
            clen.extend(lens)
            syms.append(s)
        allsym = np.concatenate(syms, dtype=np.int64, casting="same_kind")
        idx = np.repeat(np.array(offs, np.int64), np.array(clen, np.int64))
        idx += allsym
        n = allsym.shape[0]
        out = [np.empty(size, np.float64) for _ in range(2)]
        np.take(np.concatenate(flat_f), idx, out=out[0][:n])
        np.take(np.concatenate(flat_c), idx, out=out[1][:n])
        return out[0], out[1]

    def finish(self) -> bytes:
        """The coded stream (b"" when nothing was coded)."""
        if not self._n:
            return b""
        bits = 0.0
        by_alpha: dict[int, list[F64]] = {}
        lens_by_alpha: dict[int, list[int]] = {}
        for a, probs, _, lens in self._parts:
            if lens is not None:
                by_alpha.setdefault(a, []).append(probs)
                lens_by_alpha.setdefault(a, []).extend(lens)
        quantised = {
            a: quantise(g[0] if len(g) == 1 else np.concatenate(g)) for a, g in by_alpha.items()
        }
        for a, fq in quantised.items():
            p = fq / float(M)
            lens_a = np.array(lens_by_alpha[a])
            bits += float(-(p * _LOG2P[fq]).sum(axis=1) @ lens_a)  # _LOG2P[fq] = log2(p)
        for _a, fb, _, lens in self._parts:
            if lens is None:
                bits += float((PROB_BITS - _LOG2[fb]).sum())
        n = self._n
        lanes = int(min(MAX_LANES, bits / (8 * LANE_BYTES)))
        if lanes < MIN_LANES:  # small stream: one scalar coder is faster and wastes nothing
            lanes = 0
        f, c = self._per_symbol(n + lanes, quantised)
        self._parts, self._n = [], 0
        k = n
        if lanes:  # the tail: last symbols (decode order) worth ~16 bits per lane, coded first
            want, k = 16.0 * lanes + 24.0, min(n, 64 * lanes)
            while True:
                rev = np.cumsum(PROB_BITS - _LOG2[f[n - k : n][::-1].astype(np.int64)])
                if rev[-1] >= want or k == n:
                    k = min(k, int(np.searchsorted(rev, want)) + 1)
                    break
                k = min(n, 4 * k)
        tail_state, tail_words = _encode_scalar(f[n - k : n], c[n - k : n])
        cons = tail_words[::-1]  # the tail decoder's reading order
        if not lanes:  # scalar only: varint 0, tail state, tail words
            return b"\0" + np.array([tail_state], "<u4").tobytes() + _u16(cons)
        absorbed = min(lanes, len(cons))
        init = np.full(lanes, LOW, dtype=np.int64)
        init[:absorbed] += np.asarray(cons[:absorbed], dtype=np.int64)
        states, words = _encode_lanes(n - k, f, c, init)
        head = _pack_states(states)
        return b"".join(
            [
                _varint(lanes),
                _varint(n - k),
                _varint(absorbed),
                _varint(words.shape[0]),
                np.array([tail_state], "<u4").tobytes(),
                head,
                words.astype("<u2").tobytes(),
                _u16(cons[absorbed:]),
            ]
        )


_EXP_BITS = 4  # a lane's final state: bit length − 17 (0..15), then the bits below its top one


def _pack_states(states: I64) -> bytes:
    """The lanes' final states in ≈ log2 x + 3.5 bits each instead of 32: all 4-bit exponents,
    then each state's low bits (16..31 of them), bit-packed (vectorised both ways)."""
    exps = np.frexp(states.astype(np.float64))[1].astype(np.int64) - 17
    width = exps + 16
    rest = states - (np.int64(1) << width)
    j = np.arange(31)
    low = ((rest[:, None] >> j) & 1).astype(np.bool_)[j[None, :] < width[:, None]]
    e = ((exps[:, None] >> np.arange(_EXP_BITS)) & 1).astype(np.bool_).ravel()
    bits = np.concatenate([e, low])
    return np.packbits(bits, bitorder="little").tobytes()


def _unpack_states(b: bytes, pos: int, lanes: int) -> tuple[I64, int]:
    n_exp = lanes * _EXP_BITS
    if len(b) - pos < (n_exp + 7) // 8:
        raise CodecError("entropy stream truncated in its lane states")
    eb = np.unpackbits(np.frombuffer(b, np.uint8, (n_exp + 7) // 8, pos), bitorder="little")
    exps = (eb[:n_exp].reshape(lanes, _EXP_BITS).astype(np.int64) << np.arange(_EXP_BITS)).sum(1)
    width = exps + 16
    total = n_exp + int(width.sum())
    n_bytes = (total + 7) // 8
    if len(b) - pos < n_bytes:
        raise CodecError("entropy stream truncated in its lane states")
    bits = np.unpackbits(np.frombuffer(b, np.uint8, n_bytes, pos), bitorder="little")
    j = np.arange(31)
    sel = j[None, :] < width[:, None]
    mat = np.zeros((lanes, 31), np.int64)
    mat[sel] = bits[n_exp:total]
    states = (np.int64(1) << width) + (mat << j).sum(axis=1)
    return states, pos + n_bytes


def _u16(words: list[int]) -> bytes:
    return np.asarray(words, dtype="<u2").tobytes()


def _encode_scalar(f: F64, c: F64) -> tuple[int, list[int]]:
    """One rANS lane in plain Python (the tail: a few hundred symbols)."""
    x, out = LOW, []
    for fi, ci in zip(
        f[::-1].astype(np.int64).tolist(), c[::-1].astype(np.int64).tolist(), strict=True
    ):
        if x >= fi << (32 - PROB_BITS):
            out.append(x & 0xFFFF)
            x >>= 16
        x = ((x // fi) << PROB_BITS) + x % fi + ci
    return x, out


INT_LANES = 256  # up to this many lanes, the int64 loop (fewer numpy calls a row) is faster


def _encode_lanes(n: int, f: F64, c: F64, init: I64) -> tuple[I64, I64]:
    """All lanes in lock-step, last row first, over the first n symbols of f and c (arrays with
    room for the padding row; overwritten there). Its cost is ~7–10 numpy calls a row, so a
    low-entropy stream (few lanes, many rows) pays per row, not per symbol; few lanes go
    through int64 arithmetic (7 calls a row), many through float64 (10 cheaper calls)."""
    lanes = init.shape[0]
    if n == 0:
        return init.copy(), np.zeros(0, np.int64)
    rows = -(-n // lanes)
    end = rows * lanes  # identity symbols (f = M, c = 0) pad the last row
    f[n:end], c[n:end] = M, 0.0
    if lanes <= INT_LANES:
        return _encode_lanes_int(f[:end].reshape(rows, lanes), c[:end].reshape(rows, lanes), init)
    return _encode_lanes_float(f[:end].reshape(rows, lanes), c[:end].reshape(rows, lanes), init)


def _encode_lanes_int(ff64: F64, cc64: F64, init: I64) -> tuple[I64, I64]:
    """`_encode_lanes` in int64: hist[t] is the state entering row t (before it renormalises),
    so the last add of a row writes the next row's entry and no copy is needed."""
    rows, lanes = ff64.shape
    ff, cc = ff64.astype(np.int64), cc64.astype(np.int64)
    xm = ff << (32 - PROB_BITS)  # emit a word first when x ≥ f·2**17
    gg = M - ff
    hist = np.empty((rows + 1, lanes), np.int64)
    hist[rows] = init
    emit = np.empty((rows, lanes), np.bool_)
    sh, y, q = (np.empty(lanes, np.int64) for _ in range(3))
    ge, mul, rsh, fdiv, add = np.greater_equal, np.multiply, np.right_shift, np.floor_divide, np.add
    hs, es, xms, fs, gs, cs = list(hist), list(emit), list(xm), list(ff), list(gg), list(cc)
    for t in range(rows - 1, -1, -1):
        x, m = hs[t + 1], es[t]
        ge(x, xms[t], out=m)
        mul(m, 16, out=sh)
        rsh(x, sh, out=y)  # renormalise: x >> 16 where a word is emitted
        fdiv(y, fs[t], out=q)
        mul(q, gs[t], out=q)
        add(y, q, out=y)  # x + floor(x/f)·(M − f) + c = floor(x/f)·M + x mod f + c
        add(y, cs[t], out=hs[t])
    return hist[0].copy(), hist[1:][emit] & 0xFFFF


def _encode_lanes_float(ff: F64, cc: F64, init: I64) -> tuple[I64, I64]:
    """`_encode_lanes` in float64: every value is an integer below 2**48, and floor(x / f) of a
    correctly rounded quotient is exact for x < 2**32, f < 2**16 (a non-integer quotient is
    ≥ 1/f from the next integer)."""
    rows, lanes = ff.shape
    x = init.astype(np.float64)
    xm = ff * float(1 << (32 - PROB_BITS))  # emit a word first when x ≥ f·2**17
    gg = M - ff
    hist = np.empty((rows, lanes), np.float64)
    emit = np.empty((rows, lanes), np.bool_)
    xs = np.empty(lanes, np.float64)
    q = np.empty(lanes, np.float64)
    inv = 1.0 / 65536.0
    for t in range(rows - 1, -1, -1):
        m = emit[t]
        np.greater_equal(x, xm[t], out=m)
        hist[t] = x
        np.multiply(x, inv, out=xs)
        np.floor(xs, out=xs)
        np.copyto(x, xs, where=m)
        np.divide(x, ff[t], out=q)
        np.floor(q, out=q)
        q *= gg[t]
        x += q
        x += cc[t]
    return x.astype(np.int64), hist[emit].astype(np.int64) & 0xFFFF


class _Scalar:
    """One rANS lane decoded in plain Python (the head and the tail of a stream)."""

    def __init__(self, state: int, words: list[int], kern: Any = None) -> None:
        self.x, self.words, self.p = state, words, 0
        self.kern = kern  # the numba kernels (`_rans_numba`) run the loops when set
        if kern is not None:
            self._xa = np.array([state], np.int64)  # a one-lane state for the kernels
            self._wa = np.array(words, np.int64)

    def _kernel_done(self, wp: int) -> None:
        if wp == self.kern.EXHAUSTED:
            raise CodecError("entropy stream truncated (words exhausted)")
        self.p, self.x = int(wp), int(self._xa[0])

    def probs(self, p: F64, n: int) -> I64 | None:
        """n symbols under `quantise_one(p)` by the kernel, or None (nothing decoded) when
        there is no kernel or it leaves this table to numpy."""
        if self.kern is None:
            return None
        out = np.empty(n, np.int64)
        wp = self.kern.decode_table(p, n, self._xa, self._wa, self.p, 0, out)
        if wp == self.kern.FALLBACK:
            return None
        self._kernel_done(wp)
        return out

    def _refill(self, x: int) -> int:
        if x < LOW:
            if self.p >= len(self.words):
                raise CodecError("entropy stream truncated (words exhausted)")
            x = (x << 16) | self.words[self.p]
            self.p += 1
        return x

    def table(self, f: I64, c: I64, n: int) -> list[int] | I64:
        if self.kern is not None:
            out = np.empty(n, np.int64)
            self._kernel_done(self.kern.decode_lanes(f, c, n, self._xa, self._wa, self.p, 0, out))
            return out
        fl, cl = f.tolist(), c.tolist()
        c1, x, res = cl[1:], self.x, []
        for _ in range(n):
            slot = x & (M - 1)
            s = bisect.bisect_right(c1, slot)
            x = self._refill(fl[s] * (x >> PROB_BITS) + slot - cl[s])
            res.append(s)
        self.x = x
        return res

    def bits(self, shift: I64) -> list[int] | I64:
        if self.kern is not None:
            out = np.empty(shift.shape[0], np.int64)
            sh = np.ascontiguousarray(shift, dtype=np.int64)
            self._kernel_done(
                self.kern.decode_bits(sh, sh.shape[0], self._xa, self._wa, self.p, 0, out)
            )
            return out
        x, res = self.x, []
        for sh in shift.tolist():
            slot = x & (M - 1)
            s = slot >> sh
            x = self._refill(((x >> PROB_BITS) << sh) + slot - (s << sh))
            res.append(s)
        self.x = x
        return res

    def done(self) -> bool:
        return self.p == len(self.words) and self.x == LOW


class Decoder:
    """Mirror of `Encoder`: `decode(probs, n)` / `decode_bits(nbits)` in the encoder's call
    order, then `finish()` to check that the stream was consumed exactly."""

    def __init__(self, buf: bytes | memoryview, *, kernel: bool | None = None) -> None:
        """kernel: decode the lanes with the numba kernels (`_rans_numba`): None = when numba
        is importable (the edge), False = the numpy path (the result is identical)."""
        b = bytes(buf)
        off = kernel is False or (kernel is None and _NUMPY_ONLY[0])
        self._kern: Any = None if off else numba_kernels()
        self._empty = len(b) == 0
        self._lanes = self._n_main = self._pos = self._wp = self._absorbed = 0
        self._tail: _Scalar | None = None
        self._x = self._words = np.zeros(0, np.int64)
        self._words_list: list[int] | None = None
        if self._empty:
            return
        if b[0] == 0:  # scalar only
            if (len(b) - 5) % 2 or len(b) < 5:
                raise CodecError(f"entropy stream truncated or misaligned: {len(b)} bytes")
            state = int(np.frombuffer(b, "<u4", 1, 1)[0])
            if not LOW <= state < HIGH:
                raise CodecError("entropy stream: coder state out of range (corrupt stream)")
            self._tail = _Scalar(state, np.frombuffer(b, "<u2", -1, 5).tolist(), self._kern)
            return
        pos = 0
        fields = []
        for what in ("lanes", "lane symbols", "absorbed words", "lane words"):
            v, pos = _read_varint(b, pos, what)
            fields.append(v)
        lanes, n_main, absorbed, n_words = fields
        if not 1 <= lanes <= MAX_LANES or absorbed > lanes:
            raise CodecError(f"entropy stream: {lanes} lanes / {absorbed} absorbed words invalid")
        if len(b) - pos < 4:
            raise CodecError("entropy stream truncated before its tail state")
        tail_state = int(np.frombuffer(b, "<u4", 1, pos)[0])
        if not LOW <= tail_state < HIGH:
            raise CodecError("entropy stream: coder state out of range (corrupt stream)")
        self._x, pos = _unpack_states(b, pos + 4, lanes)
        if len(b) - pos < 2 * n_words or (len(b) - pos) % 2:
            raise CodecError(f"entropy stream truncated or misaligned: {len(b) - pos} bytes")
        self._words = np.frombuffer(b, "<u2", n_words, pos).astype(np.int64)
        self._tail_extra = np.frombuffer(b, "<u2", -1, pos + 2 * n_words).tolist()
        self._tail_state = tail_state
        self._lanes, self._n_main, self._absorbed = lanes, n_main, absorbed

    def decode(self, probs: F64, n: int) -> I64:
        """n symbols under the table `quantise(probs)` (mirror of `Encoder.encode`)."""
        kern = self._kern
        if kern is not None and n > 0 and not self._empty:
            p = np.ascontiguousarray(probs, dtype=np.float64)
            if p.ndim == 1 and 1 <= p.shape[0] <= MAX_ALPHABET:
                if n <= self._n_main - self._pos:  # all in the lanes
                    out = np.empty(n, np.int64)
                    wp = kern.decode_table(p, n, self._x, self._words, self._wp, self._pos, out)
                    if wp != kern.FALLBACK:
                        self._kernel_done(wp, n)
                        return out
                elif self._pos >= self._n_main:  # all in the tail
                    got = self._start_tail().probs(p, n)
                    if got is not None:
                        self._pos += n
                        return got
        f = quantise_one(probs)
        return self._decode(n, f, _cum(f), None)

    def _kernel_done(self, wp: int, n: int) -> None:
        if wp == self._kern.EXHAUSTED:
            raise CodecError("entropy stream truncated (lane words exhausted)")
        self._wp = int(wp)
        self._pos += n

    def decode_bits(self, nbits: I64) -> I64:
        """Mirror of `Encoder.encode_bits`."""
        w = np.asarray(nbits, dtype=np.int64)
        if w.shape[0] and (w.min() < 0 or w.max() > RAW_BITS):
            raise CodecError(f"raw field widths outside 0..{RAW_BITS}")
        return self._decode(w.shape[0], None, None, PROB_BITS - w)

    def _decode(self, n: int, f: I64 | None, c: I64 | None, shift: I64 | None) -> I64:
        out = np.empty(n, np.int64)
        if n == 0:
            return out
        if self._empty:
            raise CodecError("entropy stream is empty but symbols were expected")
        k = min(n, max(0, self._n_main - self._pos))
        if k:
            self._decode_lanes(k, out, f, c, shift)
        if k < n:
            tail = self._start_tail()
            if shift is None:
                assert f is not None and c is not None
                out[k:] = tail.table(f, c, n - k)
            else:
                out[k:] = tail.bits(shift[k:])
            self._pos += n - k
        return out

    def _decode_lanes(
        self, n: int, out: I64, f: I64 | None, c: I64 | None, shift: I64 | None
    ) -> None:
        lanes, x, words = self._lanes, self._x, self._words
        p, end, o = self._pos, self._pos + n, 0
        if self._kern is not None:
            kern, res = self._kern, out[:n]
            if shift is None:
                wp = kern.decode_lanes(f, c, n, x, words, self._wp, p, res)
            else:
                sh = np.ascontiguousarray(shift[:n], dtype=np.int64)
                wp = kern.decode_bits(sh, n, x, words, self._wp, p, res)
            self._kernel_done(wp, n)
            return
        if n <= SMALL_DECODE:  # a few symbols: plain Python beats ~15 numpy calls a row
            self._decode_lanes_small(n, out, f, c, shift)
            return
        while p < end:
            lane = p % lanes
            k = min(end - p, lanes - lane)
            xs = x[lane : lane + k]
            slot = xs & _MASK
            if shift is None:
                assert f is not None and c is not None
                s = np.searchsorted(c[1:], slot, side="right")
                xs = f[s] * (xs >> PROB_BITS) + slot - c[s]
            else:  # raw bits: value = slot >> shift, f = 2**shift
                sh = shift[o : o + k]
                s = slot >> sh
                xs = ((xs >> PROB_BITS) << sh) + (slot - (s << sh))
            out[o : o + k] = s
            need = xs < LOW
            cnt = int(np.count_nonzero(need))
            if cnt:
                if self._wp + cnt > words.shape[0]:
                    raise CodecError("entropy stream truncated (lane words exhausted)")
                xs[need] = (xs[need] << 16) | words[self._wp : self._wp + cnt]
                self._wp += cnt
            x[lane : lane + k] = xs
            p += k
            o += k
        self._pos = end

    def _decode_lanes_small(
        self, n: int, out: I64, f: I64 | None, c: I64 | None, shift: I64 | None
    ) -> None:
        if self._words_list is None:
            self._words_list = self._words.tolist()
        words, wp, lanes, xs = self._words_list, self._wp, self._lanes, self._x
        fl = cl = c1 = None
        if shift is None:
            assert f is not None and c is not None
            fl, cl = f.tolist(), c.tolist()
            c1 = cl[1:]
        sh = None if shift is None else shift.tolist()
        res = []
        for i in range(n):
            lane = (self._pos + i) % lanes
            x = int(xs[lane])
            slot = x & (M - 1)
            if sh is None:
                assert fl is not None and cl is not None and c1 is not None
                s = bisect.bisect_right(c1, slot)
                x = fl[s] * (x >> PROB_BITS) + slot - cl[s]
            else:
                s = slot >> sh[i]
                x = ((x >> PROB_BITS) << sh[i]) + slot - (s << sh[i])
            if x < LOW:
                if wp >= len(words):
                    raise CodecError("entropy stream truncated (lane words exhausted)")
                x = (x << 16) | words[wp]
                wp += 1
            xs[lane] = x
            res.append(s)
        out[:n] = res
        self._wp = wp
        self._pos += n

    def _start_tail(self) -> _Scalar:
        if self._tail is None:
            if self._pos != self._n_main:
                raise CodecError("entropy stream: tail started before the lanes finished")
            got = self._x[: self._absorbed] - LOW
            if (self._x[self._absorbed :] != LOW).any() or ((got < 0) | (got > 0xFFFF)).any():
                raise CodecError("entropy stream: lanes did not finish on their initial states")
            self._tail = _Scalar(self._tail_state, got.tolist() + self._tail_extra, self._kern)
        return self._tail

    def finish(self) -> None:
        """Raise CodecError unless every symbol and word of the stream was used."""
        if self._empty:
            return
        if self._pos < self._n_main:
            raise CodecError("entropy stream: fewer symbols decoded than coded")
        if not self._start_tail().done() or self._wp != self._words.shape[0]:
            raise CodecError("entropy stream has unused words or an unfinished coder state")


_NUMPY_ONLY = [False]  # set by `numpy_decoding` (benches: old and new path in one run)


@contextlib.contextmanager
def numpy_decoding() -> Iterator[None]:
    """Within this block, decoders default to the numpy path (not thread-safe: for benches)."""
    _NUMPY_ONLY[0] = True
    try:
        yield
    finally:
        _NUMPY_ONLY[0] = False


@functools.cache
def numba_kernels() -> ModuleType | None:
    """The numba lane kernels (`_rans_numba`), or None when numba is not importable (the
    robot: its process never imports numba, tests/test_architecture.py checks)."""
    try:
        from lcmtypes.codec import _rans_numba
    except ImportError:
        return None
    return _rans_numba


def warm_up_kernels() -> float | None:
    """Compile (the first time on a machine, ~1.5–3.5 s) or load from numba's cache (~0.03 s)
    the decoder's numba kernels, by decoding one small stream that reaches all three: chunks
    inside the lanes and inside the tail (`decode_table`), a chunk across both
    (`decode_lanes`), raw bits (`decode_bits`) — so that the first real decode compiles
    nothing. The edge daemon calls it before READY=1 and each recognition worker at start.
    Returns the seconds taken, or None where numba is not importable (the robot)."""
    import time

    if numba_kernels() is None:
        return None
    t = time.perf_counter()
    rng = np.random.default_rng(0)
    p = rng.random(16) + 0.05
    s = rng.choice(16, 6000, p=p / p.sum())
    w = np.full(40, 3, np.int64)
    enc = Encoder()
    for part in (s[:3000], s[3000:5990], s[5990:]):
        enc.encode(part, p)
    enc.encode_bits(np.arange(40) % 8, w)
    dec = Decoder(enc.finish(), kernel=True)
    got = [dec.decode(p, 3000), dec.decode(p, 2990), dec.decode(p, 10), dec.decode_bits(w)]
    dec.finish()
    if not (np.concatenate(got[:3]) == s).all():  # pragma: no cover - a broken kernel build
        raise CodecError("rANS kernel warm-up decoded other symbols than it coded")
    return time.perf_counter() - t


def _read_varint(b: bytes, pos: int, what: str) -> tuple[int, int]:
    v, shift = 0, 0
    while True:
        if pos >= len(b) or shift > 28:
            raise CodecError(f"entropy stream truncated or corrupt reading {what}")
        byte = b[pos]
        pos += 1
        v |= (byte & 0x7F) << shift
        shift += 7
        if not byte & 0x80:
            return v, pos
