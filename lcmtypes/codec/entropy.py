"""Adaptive context-grouped entropy coding over the codec's own interleaved rANS coder
(`rans.py`: numpy only, so the robot installs from wheels on any platform numpy supports).

Every symbol comes with a context id that the decoder can compute *before* decoding it (from
what it decoded earlier). Symbols are grouped by context (stable order inside a group) and each
group is coded in chunks of growing size (4, 8, …, 128, then ×4): a chunk is one vectorised
table (`rans.quantise`, 15-bit) built built from the counts seen so far in that
context — the carried prior (earlier levels / batches) plus this batch's earlier chunks. So the
model adapts within a batch, and across batches through `AdaptiveModel.counts`, while each
chunk is coded under one static table (the coder codes all chunks of a stream at the end, in
numpy rows across interleaved lanes).

The decoder mirrors the same chunking exactly; it only needs the context array. Residual
streams use a short main alphabet with an escape to a tail model (`encode_escaped`): short
alphabets learn faster (and the decoder's CDF search is shorter).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from lcmtypes.codec import rans
from lcmtypes.codec.rans import Decoder, Encoder
from lcmtypes.errors import CodecError

__all__ = ["Decoder", "Encoder"]

FIRST_CHUNK = 4
LAPLACE = (
    0.015  # pseudo-count of every symbol (smoothers add shape on top while a context is young)
)


class AdaptiveModel:
    """Per-context symbol counts carried from batch to batch (e.g. octree level to level).

    n_contexts: number of context ids (contexts are 0..n_contexts-1).
    alphabet: symbols are 0..alphabet-1.
    carry_cap: after each batch a context's counts are scaled down to at most this total, so the
      next batch (whose statistics may differ) overrides the prior after a few hundred symbols.
    """

    def __init__(
        self,
        n_contexts: int,
        alphabet: int,
        *,
        carry_cap: float = 256.0,
        prior: npt.NDArray[np.float64] | None = None,
        smoother: Callable[[npt.NDArray[np.float64], float], npt.NDArray[np.float64]] | None = None,
        smooth_below: float = 0.0,
        smooth_max_batch: int = 1 << 62,
        smooth_once: bool = False,
    ) -> None:
        self.alphabet = alphabet
        self.carry_cap = carry_cap
        # smoother(counts) -> extra pseudo-counts from a model with few parameters (learns
        # faster than the full histogram); used while a context has seen < smooth_below symbols
        self.smoother = smoother
        self.smooth_below = smooth_below
        self.smooth_max_batch = smooth_max_batch  # skip smoothing for contexts this busy
        # smooth_once: evaluate the smoother once per context and batch, at its first chunk,
        # and reuse it for the batch's later chunks (for costly smoothers: octree occupancy's
        # factorised model is ~10 µs a call; ~20 % of a 10 k-point octree encode otherwise)
        self.smooth_once = smooth_once
        base = np.full(alphabet, LAPLACE) if prior is None else prior.astype(np.float64) + LAPLACE
        self.counts = np.tile(base, (n_contexts, 1))
        self.totals = [float(base.sum())] * n_contexts  # running sums of `counts` rows
        self._extra: npt.NDArray[np.float64] | None = None

    def _carry(self, ctx: int, counts: npt.NDArray[np.float64], total: float) -> None:
        if total > self.carry_cap:
            counts = counts * (self.carry_cap / total)
            total = self.carry_cap
        self.counts[ctx] = counts
        self.totals[ctx] = total

    def probabilities(
        self, counts: npt.NDArray[np.float64], total: float, batch: int
    ) -> npt.NDArray[np.float64]:
        """Probabilities (unnormalised) for the next chunk of a context with `batch` symbols
        in this batch, whose `counts` sum to `total`."""
        if self.smoothing(total, batch):
            assert self.smoother is not None
            if not self.smooth_once:
                return counts + self.smoother(counts, total)
            if self._extra is None:
                self._extra = self.smoother(counts, total)
            return counts + self._extra
        return counts

    def smoothing(self, total: float, batch: int) -> bool:
        """Whether `probabilities` adds the smoother's pseudo-counts (a young context); false
        from some chunk on within a batch, as `total` only grows."""
        return (
            self.smoother is not None
            and total < self.smooth_below
            and batch <= self.smooth_max_batch
        )

    def start_context(self) -> None:
        """A new (context, batch) begins: a `smooth_once` smoother is evaluated afresh."""
        self._extra = None


@functools.lru_cache(maxsize=64)  # pure: the same tables for every model of a kind
def wrapped_laplace(
    modulus: int, weight: float = 24.0
) -> Callable[[npt.NDArray[np.float64], float], npt.NDArray[np.float64]]:
    """A smoother for residuals mod `modulus`: a two-sided geometric law whose scale is the
    mean |residual| seen so far (one parameter per context)."""
    r = np.arange(modulus)
    signed = np.minimum(r, modulus - r).astype(np.float64)
    # the law for 64 log-spaced scales 0.3 … modulus/2, precomputed (a lookup per chunk)
    scales = np.geomspace(0.3, max(0.6, modulus / 2), 64)
    q = np.exp(-1.0 / scales)[:, None]
    table = np.power(q, signed[None, :]) * (weight * (1.0 - q) / (1.0 + q))
    log_lo, log_step = math.log(scales[0]), math.log(scales[1] / scales[0])

    def smooth(counts: npt.NDArray[np.float64], total: float) -> npt.NDArray[np.float64]:
        scale = (float(counts @ signed) + 2.0) / (total + 1.0)
        level = int((math.log(max(scale, 0.3)) - log_lo) / log_step + 0.5)
        out: npt.NDArray[np.float64] = table[min(max(level, 0), 63)]
        return out

    return smooth


@functools.lru_cache(maxsize=64)
def zigzag_laplace(
    alphabet: int, weight: float = 24.0
) -> Callable[[npt.NDArray[np.float64], float], npt.NDArray[np.float64]]:
    """A smoother for zigzag-mapped residuals (0, −1, 1, −2, … → 0, 1, 2, 3, …) whose last
    symbol is an escape (it gets the law's whole tail): a two-sided geometric law with the
    scale seen so far (the escape's symbols counted at its own magnitude)."""
    s = np.arange(alphabet)
    mag = ((s + 1) // 2).astype(np.float64)
    scales = np.geomspace(0.3, 128.0, 64)
    q = np.exp(-1.0 / scales)[:, None]
    law = np.power(q, mag[None, :]) * np.where(s == 0, 1.0, 0.5)[None, :]
    law[:, -1] = np.power(q[:, 0], mag[-1]) / (1.0 - q[:, 0])  # tail beyond, both signs
    table = weight * law / law.sum(axis=1, keepdims=True)
    log_lo, log_step = math.log(scales[0]), math.log(scales[1] / scales[0])

    def smooth(counts: npt.NDArray[np.float64], total: float) -> npt.NDArray[np.float64]:
        scale = (float(counts @ mag) + 1.0) / (total + 1.0)
        level = int((math.log(max(scale, 0.3)) - log_lo) / log_step + 0.5)
        out: npt.NDArray[np.float64] = table[min(max(level, 0), 63)]
        return out

    return smooth


def zigzag(x: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """0, −1, 1, −2, 2, … → 0, 1, 2, 3, 4, …"""
    x = x.astype(np.int64, copy=False)
    out: npt.NDArray[np.int64] = (x << 1) ^ (x >> 63)
    return out


def unzigzag(u: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    u = u.astype(np.int64, copy=False)
    out: npt.NDArray[np.int64] = (u >> 1) ^ -(u & 1)
    return out


def encode_escaped(
    enc: Any,
    symbols: npt.NDArray[Any],
    contexts: npt.NDArray[Any],
    model: AdaptiveModel,
    tail: AdaptiveModel,
) -> None:
    """Symbols 0..(model.alphabet − 1 + tail.alphabet − 1): the small ones under `model` (its
    last symbol is the escape), the escaped ones' excess under `tail` (`_tail_contexts`). A
    small alphabet decodes faster (the range decoder searches the CDF) and learns faster."""
    esc = model.alphabet - 1
    encode(enc, np.minimum(symbols, esc), contexts, model)
    sel = symbols >= esc
    encode(enc, symbols[sel] - esc, _tail_contexts(contexts, sel, model, tail), tail)


def decode_escaped(
    dec: Any, contexts: npt.NDArray[Any], model: AdaptiveModel, tail: AdaptiveModel
) -> npt.NDArray[np.int64]:
    """Mirror of `encode_escaped`."""
    esc = model.alphabet - 1
    out = decode(dec, contexts, model).astype(np.int64)
    sel = out == esc
    out[sel] += decode(dec, _tail_contexts(contexts, sel, model, tail), tail)
    return out


def _tail_contexts(
    contexts: npt.NDArray[Any],
    sel: npt.NDArray[np.bool_],
    model: AdaptiveModel,
    tail: AdaptiveModel,
) -> npt.NDArray[Any]:
    """The escaped symbols' contexts in the tail model: the main model's when the tail has as
    many contexts (depth: an edge's jump size depends on the context too), else one."""
    if tail.counts.shape[0] == model.counts.shape[0]:
        out: npt.NDArray[Any] = contexts[sel]
        return out
    return np.zeros(int(sel.sum()), np.int64)


@functools.lru_cache(maxsize=64)
def geometric(
    alphabet: int, weight: float = 16.0
) -> Callable[[npt.NDArray[np.float64], float], npt.NDArray[np.float64]]:
    """A smoother for counts 0, 1, 2, …: a geometric law with the mean seen so far."""
    k = np.arange(alphabet, dtype=np.float64)

    def smooth(counts: npt.NDArray[np.float64], total: float) -> npt.NDArray[np.float64]:
        mean = (float(counts @ k) + 0.5) / (total + 1.0)
        q = mean / (1.0 + mean)
        out: npt.NDArray[np.float64] = (weight * (1.0 - q)) * np.power(q, k)
        return out

    return smooth


@functools.lru_cache(maxsize=4096)
def _chunks(n: int) -> tuple[tuple[int, int], ...]:
    """4, 8, …, 128 symbols (fast adaptation on small clouds), then ×4 (fewer coder calls)."""
    out = []
    pos, size = 0, FIRST_CHUNK
    while pos < n:
        end = min(n, pos + size)
        out.append((pos, end))
        pos, size = end, size * (2 if size < 128 else 4)
    return tuple(out)


def _chunks_from(n: int, total: float) -> tuple[tuple[int, int], ...]:
    """Chunks for a context whose counts already sum to `total` (carried from earlier batches):
    the model changes by about the same fraction per chunk, so a context that arrives with a
    learned prior starts with big chunks (fewer coder calls) and a fresh one with 4, 8, …"""
    if total < 8 * FIRST_CHUNK:
        return _chunks(n)
    return _chunks_big(n, min(int(total) // 8, 1 << 20))


@functools.lru_cache(maxsize=4096)
def _chunks_big(n: int, first: int) -> tuple[tuple[int, int], ...]:
    out = []
    pos, size = 0, first
    while pos < n:
        end = min(n, pos + size)
        out.append((pos, end))
        pos, size = end, size * (2 if size < 128 else 4)
    return tuple(out)


@functools.lru_cache(maxsize=4096)
def _chunk_lens(n: int, total: float) -> tuple[int, ...]:
    """The chunk lengths of `_chunks_from(n, total)`."""
    return tuple(b - a for a, b in _chunks_from(n, total))


def _group(contexts: npt.NDArray[Any], n_contexts: int) -> tuple[npt.NDArray[np.intp], Any]:
    # small unsigned keys make numpy's stable sort a radix sort (several times faster)
    key = contexts.astype(np.uint8 if n_contexts <= 256 else np.uint16)
    order = np.argsort(key, kind="stable")
    counts = np.bincount(contexts, minlength=n_contexts)
    return order, counts


def encode(
    enc: Any,
    symbols: npt.NDArray[Any],
    contexts: npt.NDArray[Any],
    model: AdaptiveModel,
) -> None:
    """Append `symbols` (ints in 0..alphabet-1) coded under `contexts` to range encoder `enc`:
    per context its chunks' tables (`_tables`, the decoder's order of operations), then one
    `encode_chunks` call for them (the symbols were range-checked once here)."""
    if symbols.shape[0] == 0:
        return
    alpha = model.alphabet
    order, per_ctx = _group(contexts, model.counts.shape[0])
    grouped = symbols[order].astype(np.intp)
    if int(grouped.min()) < 0 or int(grouped.max()) >= alpha:
        raise CodecError(f"symbol outside its alphabet of {alpha}")
    start = 0
    for ctx in np.flatnonzero(per_ctx).tolist():
        n = int(per_ctx[ctx])
        seg = grouped[start : start + n]
        start += n
        probs, lens, counts, total = _tables(model, ctx, seg)
        enc.encode_chunks(seg, probs, lens, check=False)
        model._carry(ctx, counts, total)


def _tables(
    model: AdaptiveModel, c: int, seg: npt.NDArray[np.intp]
) -> tuple[npt.NDArray[np.float64], tuple[int, ...], npt.NDArray[np.float64], float]:
    """(tables (k, alphabet), chunk lengths, counts and total after the batch) of one
    context's chunks, chunk by chunk as the decoder computes them (bit-identical floats)."""
    n, total = seg.shape[0], model.totals[c]
    lens = _chunk_lens(n, total)
    probs = np.empty((len(lens), model.alphabet), np.float64)
    counts = model.counts[c].copy()
    model.start_context()
    pos = 0
    for j, ln in enumerate(lens):
        probs[j] = model.probabilities(counts, total, n)
        counts += np.bincount(seg[pos : pos + ln], minlength=model.alphabet)
        total += ln
        pos += ln
    return probs, lens, counts, total


def decode(dec: Any, contexts: npt.NDArray[Any], model: AdaptiveModel) -> npt.NDArray[np.int32]:
    """Decode one symbol per entry of `contexts` from range decoder `dec` (mirror of `encode`)."""
    n_total = contexts.shape[0]
    out = np.empty(n_total, dtype=np.int32)
    if n_total == 0:
        return out
    order, per_ctx = _group(contexts, model.counts.shape[0])
    grouped = np.empty(n_total, dtype=np.int32)
    start = 0
    try:
        for ctx in np.flatnonzero(per_ctx):
            n = int(per_ctx[ctx])
            c = int(ctx)
            counts = model.counts[c].copy()
            total = model.totals[c]
            model.start_context()
            for a, b in _chunks_from(n, total):
                probs = model.probabilities(counts, total, n)
                part = dec.decode(probs, b - a)
                grouped[start + a : start + b] = part
                counts += np.bincount(part, minlength=model.alphabet)
                total += b - a
            start += n
            model._carry(c, counts, total)
    except CodecError:
        raise
    except (ValueError, IndexError, OverflowError) as exc:  # defensive: never a bare crash
        raise CodecError(f"entropy-coded stream is corrupt or truncated: {exc}") from exc
    out[order] = grouped
    return out


MAX_RAW_BITS = 24  # raw escapes: values < 2**24
_RAW_PROBS = np.ones(MAX_RAW_BITS + 1)


def _raw_pieces(nbits: npt.NDArray[np.int64]) -> tuple[npt.NDArray[np.int64], ...]:
    low = np.maximum(nbits - 1, 0)  # bits below the leading one
    w1 = np.minimum(low, rans.RAW_BITS)
    return low, w1, low - w1


def encode_raw(enc: Any, values: npt.NDArray[Any]) -> None:
    """Code non-negative ints < 2**24 (rare escapes): a bit-length symbol, then the bits below
    the leading one in up to two raw pieces (12 + 11 bits)."""
    v = np.asarray(values, dtype=np.int64)
    if v.shape[0] == 0:
        return
    if v.min() < 0 or v.max() >= 1 << MAX_RAW_BITS:
        raise CodecError(f"raw value outside 0..2**{MAX_RAW_BITS}")
    nbits = np.zeros(v.shape[0], dtype=np.int64)
    nz = v > 0
    nbits[nz] = np.floor(np.log2(v[nz])).astype(np.int64) + 1
    enc.encode(nbits, _RAW_PROBS)
    low, w1, w2 = _raw_pieces(nbits)
    rest = v - np.where(nbits > 0, 1 << low, 0)
    enc.encode_bits(rest & ((1 << w1) - 1), w1)
    sel = w2 > 0
    enc.encode_bits(rest[sel] >> w1[sel], w2[sel])


def decode_raw(dec: Any, n: int) -> npt.NDArray[np.int64]:
    """Mirror of `encode_raw` for `n` values."""
    nbits = dec.decode(_RAW_PROBS, n)
    low, w1, w2 = _raw_pieces(nbits)
    rest = dec.decode_bits(w1)
    sel = w2 > 0
    rest[sel] |= dec.decode_bits(w2[sel]) << w1[sel]
    out: npt.NDArray[np.int64] = np.where(nbits > 0, 1 << low, 0) + rest
    return out
