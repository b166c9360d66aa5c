"""Organized mode's colour: three planes on the depth plane's interlace passes.

Planes (mod M = 2**bits): R − G + M/2, B − G + M/2 and G. Each pixel is predicted spatially
from six neighbours (edge-directed across clear edges, see `_spatial`), the local activity as
context. Then the inter-channel step ("chroma from luma" run backwards): a lit surface's three
channels move together — shading scales all three by its albedo, the sensor's luminance noise
adds the same to each — so the spatial residuals of the planes are nearly proportional. R − G
is coded first; B − G's and G's residuals are predicted as α·(R − G's residual), one α per
plane and cloud (least squares on the encoder, sent in 1/64 steps at the start of the colour
stream; α = 0 is the plain spatial coder). On the simulator's close-ups this halves B − G's
cost and takes the shading out of G, leaving its sensor noise.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import numpy.typing as npt

from lcmtypes.codec import entropy
from lcmtypes.codec.organized import PAD_ROWS, _Pass, padded
from lcmtypes.errors import CodecError

IntArr = npt.NDArray[np.int64]
_CACT_EDGES = np.array([3, 6, 12, 24])  # colour activity buckets with 6 neighbours, 0..4
_CDIFF_EDGES = np.array([3, 9])  # colour |above − below| buckets with 2 neighbours, 0..2
EDGE_T = 4  # use the directional predictor only across a clear edge (sensor noise ≈ 3)
N_COLOUR_CTX = 10  # chain, 5 six-neighbour activity buckets, 3 two-neighbour buckets, 1-sided
_CACT_LUT = np.searchsorted(_CACT_EDGES, np.arange(32), side="right") + 1
_CDIFF_LUT = np.searchsorted(_CDIFF_EDGES, np.arange(16), side="right") + 6
ALPHA_SHIFT = 6  # α in 1/64 steps
ALPHA_MAX = 4 << ALPHA_SHIFT  # |α| < 4
CODE_ORDER = (1, 2, 0)  # R − G first (the guide), then B − G and G predicted from it


COLOUR_ESC = 15  # residuals |r| ≥ 8 (zigzag ≥ 15) escape to a tail model: a short CDF decodes fast


def _main_alphabet(m: int) -> int:
    return m if m <= 2 * (COLOUR_ESC + 1) else COLOUR_ESC + 1


@functools.lru_cache(maxsize=16)
def colour_prior(m: int) -> npt.NDArray[np.float64]:
    """A two-sided geometric prior (total weight 32) on zigzag residuals mod m, the escape
    symbol (if any) holding the tail."""
    a = _main_alphabet(m)
    s = np.arange(m)
    p = np.exp2(-((s + 1) // 2) / max(1.0, m / 64))
    out = p[:a].copy()
    out[-1] += float(p[a:].sum())
    res: npt.NDArray[np.float64] = 32.0 * out / float(out.sum())
    return res


def colour_models(m: int) -> tuple[entropy.AdaptiveModel, entropy.AdaptiveModel | None]:
    """(main, tail) models for one plane's zigzag residuals mod m over all passes; no tail
    (and no escape) when the whole alphabet is small."""
    a = _main_alphabet(m)
    main = entropy.AdaptiveModel(
        N_COLOUR_CTX, a, prior=colour_prior(m), smoother=entropy.zigzag_laplace(a),
        smooth_below=1000.0,
    )  # fmt: skip
    if a == m:
        return main, None
    tail = entropy.AdaptiveModel(
        1, m - a + 1, smoother=entropy.geometric(m - a + 1), smooth_below=1000.0
    )
    return main, tail


def _encode_plane(
    enc: object,
    r: IntArr,
    ctx: IntArr,
    models: tuple[entropy.AdaptiveModel, entropy.AdaptiveModel | None],
) -> None:
    main, tail = models
    if tail is None:
        entropy.encode(enc, r, ctx, main)
    else:
        entropy.encode_escaped(enc, r, ctx, main, tail)


def _decode_plane(
    dec: object, ctx: IntArr, models: tuple[entropy.AdaptiveModel, entropy.AdaptiveModel | None]
) -> IntArr:
    main, tail = models
    if tail is None:
        return entropy.decode(dec, ctx, main).astype(np.int64)
    return entropy.decode_escaped(dec, ctx, main, tail)


def colour_planes(rgb: npt.NDArray[np.uint8], bits: int) -> list[IntArr]:
    """(G, R − G + M/2, B − G + M/2) mod M at `bits` per channel, M = 2**bits (the chroma
    planes sit mid-range for greyish colours, away from the wrap)."""
    q = (rgb >> np.uint8(8 - bits)).astype(np.int64)
    m = 1 << bits
    g = q[..., 1]
    return [g, (q[..., 0] - g + m // 2) % m, (q[..., 2] - g + m // 2) % m]


def channels_from_planes(planes: list[npt.NDArray[Any]], bits: int) -> list[npt.NDArray[Any]]:
    """Inverse of `colour_planes`: [R, G, B] at `bits` (int arrays of the planes' dtype)."""
    m = 1 << bits
    g = planes[0] & (m - 1)
    return [(planes[1] - m // 2 + g) & (m - 1), g, (planes[2] - m // 2 + g) & (m - 1)]


KERNELS = 3  # 0 switched (mean, edge-directed across clear edges), 1 mean, 2 edge-directed


def _spatial(
    p: _Pass, plane: npt.NDArray[np.int16], kernels: tuple[int, ...]
) -> tuple[IntArr, list[IntArr]]:
    """(context, [prediction per kernel in `kernels`]) of every pixel of a colour pass;
    `plane` is the padded int16 plane. Computed on whole rows (views of the rows d above and
    below), then the pass's valid pixels are taken. Where the six neighbours (above, below
    and their left/right) are known, the kernels are: 1, their weighted mean (2, 1, 1)/8 —
    it averages a noisy plane's sensor noise; 2, the mean of the pair (vertical or diagonal)
    that agrees best — sharper on noise-free planes (chroma); 0, 1 switching to 2 across a
    clear edge. Elsewhere: the mean of above/below, or the one that is known."""
    n = p.fallback.shape[0]
    if p.d == 0:
        return np.zeros(n, np.int64), [np.zeros(n, np.int64) for _ in kernels]
    up, dn = plane[p.up, 1:-1], plane[p.dn, 1:-1]
    both = p.up_ok & p.dn_ok
    dv = np.abs(up - dn)
    ctx = np.where(both, _CDIFF_LUT[np.minimum(dv, 15)], 9)
    base = np.where(both, (up + dn + 1) >> 1, np.where(p.up_ok, up, np.where(p.dn_ok, dn, 0)))
    ul, ur, dl, dr = plane[p.up, :-2], plane[p.up, 2:], plane[p.dn, :-2], plane[p.dn, 2:]
    sv, s1, s2 = up + dn, ul + dr, ur + dl
    d1, d2 = np.abs(ul - dr), np.abs(ur - dl)
    m12 = np.minimum(d1, d2)
    mean = (2 * sv + s1 + s2 + 4) >> 3
    pair = np.where(dv <= m12, sv, np.where(d1 <= d2, s1, s2))  # the best-agreeing pair's sum
    directed = (pair + 1) >> 1
    preds = []
    for k in kernels:
        if k == 0:
            edge = np.maximum(dv, np.maximum(d1, d2)) > 2 * np.minimum(dv, m12) + EDGE_T
            six = np.where(edge, directed, mean)
        else:
            six = mean if k == 1 else directed
        preds.append(np.where(p.all6, six, base)[p.sel].astype(np.int64))
    act = dv + np.abs(ul - ur) + np.abs(dl - dr) + np.abs(ul - dl)
    ctx = np.where(p.all6, _CACT_LUT[np.minimum(act, 31)], ctx)
    c: IntArr = ctx[p.sel].astype(np.int64)
    c[p.fallback] = 0
    return c, preds


def _signed(r: IntArr, m: int) -> IntArr:
    return ((r + m // 2) & (m - 1)) - m // 2


def _residuals(
    plane: npt.NDArray[Any], geo: list[_Pass], m: int, kernels: tuple[int, ...]
) -> list[list[tuple[IntArr, IntArr]]]:
    """Per kernel in `kernels`, (context, signed spatial residual) of every pass of `plane`
    (ints 0..m − 1; `plane` may already be padded int16)."""
    flat = (
        plane if plane.dtype == np.int16 and plane.shape[0] > len(geo) else padded(plane, np.int16)
    )
    out: list[list[tuple[IntArr, IntArr]]] = [[] for _ in kernels]
    for p in geo:
        v = flat[p.rows, 1:-1][p.sel].astype(np.int64)
        ctx, preds = _spatial(p, flat, kernels)
        chain = np.diff(v[p.fallback], prepend=0)
        for k, pred in enumerate(preds):
            res = v - pred
            res[p.fallback] = chain
            out[k].append((ctx, _signed(res, m)))
    return out


def _fit_alpha(guide: list[IntArr], res: list[tuple[IntArr, IntArr]]) -> int:
    """Least-squares factor of `res` on `guide`, in 1/2**ALPHA_SHIFT steps. The dot products are
    int64 (exact: |residuals| < 2**8, so < 2**38 for 4 M pixels — the float64 products they
    replace were exact too, so streams are unchanged); a float64 `@` went to BLAS, whose
    threads woke up for every call (on a loaded 2-core machine ~5 ms an encode in thread
    time, unless OPENBLAS_NUM_THREADS=1, which the robot's daemon does not set)."""
    x = np.concatenate(guide).astype(np.int64)
    y = np.concatenate([r for _, r in res]).astype(np.int64)
    den = int(np.dot(x, x))
    a = 0.0 if den == 0 else int(np.dot(x, y)) / den
    return int(np.clip(round(a * (1 << ALPHA_SHIFT)), -ALPHA_MAX + 1, ALPHA_MAX - 1))


def _from_guide(g: IntArr, alpha: int) -> IntArr:
    out: IntArr = (alpha * g + (1 << (ALPHA_SHIFT - 1))) >> ALPHA_SHIFT
    return out


def _cost(res: list[tuple[IntArr, IntArr]]) -> int:
    """Sum of |residual|: for two-sided geometric residuals their coded size grows with it."""
    return sum(int(np.abs(r).sum()) for _, r in res)


SAMPLE_D = 4  # kernels are chosen on the pass of rows 4 mod 8 (an eighth of the pixels)
SWITCH_GAIN = 0.97  # a guided plane leaves its guide's kernel only to save > 3 % (decode cost)


def _choose_kernels(planes: list[IntArr], geo: list[_Pass], m: int) -> list[int]:
    """Kernels for the planes in CODE_ORDER, chosen on the sample pass (rows SAMPLE_D mod
    2·SAMPLE_D) by the residuals' size after the inter-channel step; a guided
    plane is predicted with the same kernel as the guide residual it uses."""
    sample = [p for p in geo if p.d == SAMPLE_D] or geo
    every = tuple(range(KERNELS))
    first = _residuals(planes[CODE_ORDER[0]], sample, m, every)
    kernels = [min(every, key=lambda k: _cost(first[k]))]
    for i in CODE_ORDER[1:]:
        costs = []
        for k, res in enumerate(_residuals(planes[i], sample, m, every)):
            guide = [r for _, r in first[k]]
            a = _fit_alpha(guide, res)
            out = [(c, r - _from_guide(g, a)) for (c, r), g in zip(res, guide, strict=True)]
            costs.append(_cost(out))
        k = min(every, key=lambda j: costs[j])
        kernels.append(k if costs[k] < SWITCH_GAIN * costs[kernels[0]] else kernels[0])
    return kernels


def encode_colour(enc: object, planes: list[IntArr], geo: list[_Pass], bits: int) -> None:
    """Code the three planes of `colour_planes` (ints 0..2**bits − 1) on the passes `geo`:
    R − G with its kernel, then B − G and G, each with its kernel and the guide's residual
    under that kernel times α (kernels and factors first in the stream)."""
    m = 1 << bits
    kernels = _choose_kernels(planes, geo, m)
    guide_plane = padded(planes[CODE_ORDER[0]], np.int16)
    need = tuple(dict.fromkeys(kernels))
    guides = dict(zip(need, _residuals(guide_plane, geo, m, need), strict=True))
    chosen, alphas = [guides[kernels[0]]], []
    for i, k in zip(CODE_ORDER[1:], kernels[1:], strict=True):
        res = _residuals(planes[i], geo, m, (k,))[0]
        guide = [r for _, r in guides[k]]
        a = _fit_alpha(guide, res)
        alphas.append(a)
        chosen.append(
            [(c, _signed(r - _from_guide(g, a), m)) for (c, r), g in zip(res, guide, strict=True)]
        )
    entropy.encode_raw(enc, np.array([a + ALPHA_MAX for a in alphas] + kernels))
    for plane_res in chosen:
        models = colour_models(m)
        for ctx, r in plane_res:
            _encode_plane(enc, entropy.zigzag(r), ctx, models)


def decode_colour(
    dec: object, shape: tuple[int, int], geo: list[_Pass], bits: int
) -> list[npt.NDArray[np.int16]]:
    """Mirror of `encode_colour`; returns the (h, w) int16 planes in `colour_planes` order."""
    m = 1 << bits
    head = entropy.decode_raw(dec, 5)
    raw = head[:2] - ALPHA_MAX
    if int(np.abs(raw).max()) >= ALPHA_MAX:
        raise CodecError(
            f"corrupt colour stream: inter-channel factors {raw.tolist()} out of range"
        )
    if int(head[2:].max()) >= KERNELS:
        raise CodecError(f"corrupt colour stream: unknown prediction kernels {head[2:].tolist()}")
    alphas = [int(a) for a in raw]
    kernels = [int(k) for k in head[2:]]
    out: list[npt.NDArray[np.int16]] = [np.zeros((0, 0), np.int16)] * 3
    # the guide's residuals under every kernel a guided plane uses, from the guide's own pass
    # (the other kernels' predictions share the guide kernel's intermediate sums)
    need = tuple(dict.fromkeys(kernels))
    guides: dict[int, list[IntArr]] = {kern: [] for kern in need}
    for k, i in enumerate(CODE_ORDER):
        kern = kernels[k]
        flat = np.zeros((shape[0] + PAD_ROWS, shape[1] + 2), dtype=np.int16)
        models = colour_models(m)
        for j, p in enumerate(geo):
            ctx, preds = _spatial(p, flat, need if k == 0 else (kern,))
            r = entropy.unzigzag(_decode_plane(dec, ctx, models))
            if k:
                r = r + _from_guide(guides[kern][j], alphas[k - 1])
            v = (preds[0] + r) & (m - 1)
            chain = np.cumsum(r[p.fallback]) & (m - 1)
            v[p.fallback] = chain
            if k == 0:
                guides[kern].append(_signed(r, m))
                for other, pred in zip(need[1:], preds[1:], strict=True):
                    g = v - pred
                    g[p.fallback] = r[p.fallback]
                    guides[other].append(_signed(g, m))
            view = flat[p.rows, 1:-1]
            view[p.sel] = v
        out[i] = flat[: shape[0], 1:-1]
    return out
