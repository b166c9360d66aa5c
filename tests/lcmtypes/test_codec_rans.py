"""The codec's own rANS coder (lcmtypes/codec/rans.py): round trips in its scalar and
interleaved-lane modes, raw fields, hostile streams, and the install/determinism facts the robot
relies on (no constriction, byte-identical output for a fixed input)."""

from __future__ import annotations

import contextlib
import hashlib
import subprocess
import sys
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcmtypes.codec import CodecError, UnknownVersionError, decode, encode, encode_organized, rans
from lcmtypes.codec.entropy import AdaptiveModel
from lcmtypes.codec.header import HEADER_BYTES

Calls = list[tuple[str, np.ndarray, np.ndarray]]


def _random_calls(seed: int, n_symbols: int) -> Calls:
    rng = np.random.default_rng(seed)
    calls: Calls = []
    total = 0
    while total < n_symbols:
        k = int(rng.integers(1, 700))
        a = int(rng.integers(1, 300))
        p = rng.random(a) ** 6 + 1e-4  # skewed tables, some symbols far below 2**-15
        s = rng.choice(a, k, p=p / p.sum())
        calls.append(("t", p, s))
        total += k
        if rng.random() < 0.2:
            w = rng.integers(0, rans.RAW_BITS + 1, int(rng.integers(1, 20)))
            v = rng.integers(0, 1 << rans.RAW_BITS, w.shape[0]) & ((1 << w) - 1)
            calls.append(("b", w, v))
    return calls


def _encode(calls: Calls) -> bytes:
    enc = rans.Encoder()
    for kind, a, b in calls:
        if kind == "t":
            enc.encode(b, a)
        else:
            enc.encode_bits(b, a)
    return enc.finish()


def _decode(data: bytes, calls: Calls) -> None:
    dec = rans.Decoder(data)
    for kind, a, b in calls:
        got = dec.decode(a, b.shape[0]) if kind == "t" else dec.decode_bits(a)
        assert (got == b).all()
    dec.finish()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.sampled_from([1, 50, 3000, 40_000]))
def test_round_trip_scalar_and_lanes(seed: int, n: int) -> None:
    calls = _random_calls(seed, n)
    _decode(_encode(calls), calls)


def test_lanes_mode_is_used_and_costs_little() -> None:
    """A big stream goes through many lanes and still costs < 1.5 % over its tables' ideal."""
    rng = np.random.default_rng(0)
    p = rng.random(16) ** 3 + 0.01
    s = rng.choice(16, 200_000, p=p / p.sum())
    enc = rans.Encoder()
    enc.encode(s, p)
    data = enc.finish()
    dec = rans.Decoder(data)
    assert dec._lanes >= rans.MIN_LANES
    assert (dec.decode(p, s.shape[0]) == s).all()
    dec.finish()
    f = rans.quantise(p)
    ideal = float((rans.PROB_BITS - np.log2(f[s])).sum()) / 8
    assert len(data) < 1.015 * ideal


def test_quantise_sums_to_the_precision_and_keeps_every_symbol() -> None:
    rng = np.random.default_rng(1)
    for a in (1, 2, 16, 255, 4096):
        p = rng.random((5, a)) ** 8
        p[:, 0] = 1e-12  # vanishing probabilities still get a frequency of 1
        f = rans.quantise(p)
        assert (f.sum(axis=1) == rans.M).all() and (f >= 1).all()
        assert (rans.quantise(p[2]) == f[2]).all()  # one table alone = the same table batched
        assert all((rans.quantise_one(p[k]) == f[k]).all() for k in range(5))  # decoder's path


def test_truncated_and_corrupt_streams_raise_codec_error() -> None:
    calls = _random_calls(5, 40_000)
    data = _encode(calls)
    for cut in (0, 1, 3, 7, len(data) // 2, len(data) - 2):
        with pytest.raises(CodecError):
            _decode(data[:cut], calls)
    with pytest.raises(CodecError):  # trailing words
        _decode(data + b"\0\0", calls)
    rng = np.random.default_rng(2)
    for _ in range(30):
        buf = bytearray(data)
        buf[int(rng.integers(0, len(buf)))] ^= 1 << int(rng.integers(0, 8))
        # a flipped bit either decodes (to other symbols) or is a CodecError
        with contextlib.suppress(CodecError, AssertionError):
            _decode(bytes(buf), calls)


def test_unknown_format_version_is_a_typed_error() -> None:
    data = bytearray(encode(np.array([[0, 0, 0], [0.01, 0, 0], [0, 0.02, 0]]), None))
    data[4] = 2  # a version-2 (constriction-coded) payload from an older robot
    with pytest.raises(UnknownVersionError, match="unknown codec version 2"):
        decode(bytes(data))
    assert len(data) > HEADER_BYTES


def test_agent_codec_needs_no_constriction() -> None:
    """The robot's install has no constriction (no linux aarch64 wheel): the codec must import
    and round-trip with it unimportable."""
    code = textwrap.dedent(
        """
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "constriction":
                    raise ImportError("constriction is not installed on the robot")
        sys.meta_path.insert(0, Block())
        import numpy as np
        from lcmtypes.codec import decode, encode, encode_organized
        pts = np.random.default_rng(0).normal(size=(500, 3))
        got, _ = decode(encode(pts, None, resolution=0.01))
        assert got.shape == (500, 3)
        depth = np.full((40, 50), 1.5, np.float32)
        from types import SimpleNamespace
        k = SimpleNamespace(fx=50.0, fy=50.0, cx=25.0, cy=20.0)
        got, _ = decode(encode_organized(depth, None, intrinsics=k))
        assert got.shape == (2000, 3)
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def _integer_scene() -> tuple[np.ndarray, np.ndarray]:
    """A depth image and colours from integer arithmetic only (identical on every platform)."""
    v, u = np.mgrid[0:120, 0:160]
    mm = 900 + (u * 3 + v * 2) + ((u // 20 + v // 15) % 3) * 40 + (u * 7 + v * 13) % 5
    depth = (mm / 1000.0).astype(np.float32)
    depth[(u - 80) ** 2 + (v - 60) ** 2 < 200] = 0.0
    rgb = np.stack([(u * 5 + v) % 256, (v * 3) % 256, (u * v) % 256], axis=-1).astype(np.uint8)
    return depth, rgb


def test_encoding_is_deterministic_for_a_fixed_input() -> None:
    """Byte-identical output for a fixed input (the arm64 check compares these digests with
    x86_64's: any float difference in the models would change them)."""
    depth, rgb = _integer_scene()
    k = SimpleNamespace(fx=140.0, fy=140.0, cx=80.0, cy=60.0)
    org = encode_organized(depth, rgb, intrinsics=k, max_error=0.001)
    v, u = np.nonzero(depth > 0)
    z = depth[v, u].astype(np.float64)
    pts = np.stack([(u - 80.0) / 140.0 * z, (v - 60.0) / 140.0 * z, z], axis=1)
    octree = encode(pts, rgb[v, u], resolution=0.002)
    assert org == encode_organized(depth, rgb, intrinsics=k, max_error=0.001)
    digests = [hashlib.sha256(d).hexdigest()[:16] for d in (org, octree)]
    assert digests == GOLDEN, digests
    for d in (org, octree):
        assert decode(d)[0].shape[0] == z.shape[0]


GOLDEN = ["1f3b7df94148aa19", "f5b2bf6f82677258"]  # codec version 3, x86_64 (numpy 2.4)


def _reference_encode(
    enc: rans.Encoder, symbols: np.ndarray, contexts: np.ndarray, model: AdaptiveModel
) -> None:
    """`entropy.encode` as it was before it batched all chunks (one table and one counts update
    per chunk, `AdaptiveModel.probabilities`), the decoder's own order of operations."""
    from lcmtypes.codec import entropy

    order, per_ctx = entropy._group(contexts, model.counts.shape[0])
    grouped = symbols[order].astype(np.intp)
    start = 0
    for ctx in np.flatnonzero(per_ctx):
        n = int(per_ctx[ctx])
        seg = grouped[start : start + n]
        start += n
        c = int(ctx)
        counts, total = model.counts[c].copy(), model.totals[c]
        model.start_context()
        for a, b in entropy._chunks_from(n, total):
            enc.encode(seg[a:b], model.probabilities(counts, total, n))
            counts += np.bincount(seg[a:b], minlength=model.alphabet)
            total += b - a
        model._carry(c, counts, total)


def _models() -> list[AdaptiveModel]:
    from lcmtypes.codec import colour_grid, entropy, octree

    return [
        entropy.AdaptiveModel(7, 12),
        entropy.AdaptiveModel(5, 16, smoother=entropy.zigzag_laplace(16), smooth_below=300.0),
        entropy.AdaptiveModel(
            3,
            9,
            smoother=entropy.geometric(9),
            smooth_below=80.0,
            smooth_max_batch=40,
            carry_cap=64.0,
        ),
        colour_grid.colour_models(256)[0],
        octree.occupancy_model(),  # smooth_once, smooth_max_batch
    ]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_batched_entropy_encode_is_the_per_chunk_stream(seed: int) -> None:
    """`entropy.encode` builds a context's chunk tables in one array and hands them to
    `encode_chunks` in one call: the tables must be bit-identical (not just close) to coding
    chunk by chunk, over several batches (carried counts, carry caps, smoothers, smooth_once),
    or the decoder — which goes chunk by chunk — would read other tables."""
    import copy

    from lcmtypes.codec import entropy

    rng = np.random.default_rng(seed)
    for model in _models():
        mine, ref = copy.deepcopy(model), copy.deepcopy(model)
        e1, e2 = rans.Encoder(), rans.Encoder()
        n_ctx, a = mine.counts.shape
        for _ in range(3):  # batches: the counts carry
            n = int(rng.choice([0, 1, 5, 60, 700, 5000]))
            ctx = rng.integers(0, n_ctx, n) if rng.random() < 0.7 else np.zeros(n, np.int64)
            sym = np.minimum(rng.geometric(0.3, n) - 1, a - 1)
            entropy.encode(e1, sym, ctx, mine)
            _reference_encode(e2, sym, ctx, ref)
            assert np.array_equal(mine.counts, ref.counts) and mine.totals == ref.totals
        assert np.array_equal(*(_tables(e) for e in (e1, e2)))  # bit for bit, not just close
        assert e1.finish() == e2.finish()


def _tables(enc: rans.Encoder) -> np.ndarray:
    rows = [p for a, p, _, lens in enc._parts if lens is not None]
    return np.concatenate(rows) if rows else np.zeros((0, 0))


def test_encode_chunks_is_one_encode_per_chunk_and_checks_symbols() -> None:
    rng = np.random.default_rng(4)
    probs = rng.random((4, 10)) + 0.01
    lens = (3, 1, 50, 7)
    syms = rng.integers(0, 10, sum(lens))
    one, many = rans.Encoder(), rans.Encoder()
    one.encode_chunks(syms, probs, lens)
    pos = 0
    for p, n in zip(probs, lens, strict=True):
        many.encode(syms[pos : pos + n], p)
        pos += n
    assert one.finish() == many.finish()
    with pytest.raises(CodecError, match="alphabet of 10"):
        rans.Encoder().encode_chunks(np.array([10]), probs[:1], (1,))
    with pytest.raises(CodecError, match="chunk lengths"):
        rans.Encoder().encode_chunks(syms, probs, (1, 2, 3, 4))


@pytest.mark.parametrize("lanes", [16, 37, rans.INT_LANES, rans.INT_LANES + 1, 700])
def test_int_and_float_lane_loops_agree(lanes: int) -> None:
    """The two exact lane loops (int64 for few lanes, float64 for many) give the same states
    and words, so the choice between them never changes a stream."""
    rng = np.random.default_rng(lanes)
    rows = 40
    n = lanes * rows - 3
    f = rng.integers(1, rans.M, n + lanes).astype(np.float64)
    f[: n // 3] = rng.integers(rans.M - 40, rans.M, n // 3)  # near-certain symbols
    c = np.floor(rng.random(n + lanes) * (rans.M - f + 1))
    init = rans.LOW + rng.integers(0, 1 << 16, lanes)
    end = rows * lanes
    f[n:end], c[n:end] = rans.M, 0.0
    shape = (rows, lanes)
    a = rans._encode_lanes_int(f[:end].reshape(shape), c[:end].reshape(shape), init)
    b = rans._encode_lanes_float(f[:end].reshape(shape), c[:end].reshape(shape), init)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[1].shape[0] > 0
