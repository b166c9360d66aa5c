"""The decoder's numba lane kernels (lcmtypes/codec/_rans_numba.py, the edge's fast path)
against its numpy path: the same symbols, states and words consumed for random streams, the
same typed errors (and messages) for hostile ones, and the numpy fallback when numba is
missing (the robot)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcmtypes.codec import CodecError, decode, encode_organized, rans
from tests.lcmtypes.test_codec_rans import Calls, _encode, _integer_scene, _random_calls

pytestmark = pytest.mark.skipif(rans.numba_kernels() is None, reason="numba not installed")


def _run(data: bytes, calls: Calls, kernel: bool) -> list[object]:
    """Every call's result (symbols, or the error's type and message), then the final state."""
    got: list[object] = []
    try:
        dec = rans.Decoder(data, kernel=kernel)
    except CodecError as exc:
        return [("init", type(exc), str(exc))]
    assert (dec._kern is not None) == kernel
    for kind, a, b in calls:
        try:
            r = dec.decode(a, b.shape[0]) if kind == "t" else dec.decode_bits(a)
            got.append(np.asarray(r, np.int64).tolist())
        except CodecError as exc:
            got.append((type(exc), str(exc)))
            return got
    try:
        dec.finish()
        got.append("finished")
    except CodecError as exc:
        got.append((type(exc), str(exc)))
    got.append((dec._pos, dec._wp, dec._x.tolist()))
    return got


def _same(data: bytes, calls: Calls) -> list[object]:
    fast, slow = _run(data, calls, True), _run(data, calls, False)
    assert fast == slow
    return fast


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.sampled_from([1, 50, 3000, 40_000]))
def test_random_streams_decode_identically(seed: int, n: int) -> None:
    calls = _random_calls(seed, n)
    got = _same(_encode(calls), calls)
    assert "finished" in got


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    n=st.sampled_from([50, 3000, 40_000]),
    flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 7)), min_size=1, max_size=4),
    cut=st.one_of(st.none(), st.floats(0, 1)),
    extra=st.binary(max_size=4),
)
def test_hostile_streams_give_the_same_symbols_or_errors(
    seed: int, n: int, flips: list[tuple[float, int]], cut: float | None, extra: bytes
) -> None:
    """Bit flips, truncation and trailing bytes: both paths agree on every call's symbols, or
    raise the same CodecError at the same call, and end in the same state."""
    calls = _random_calls(seed, n)
    buf = bytearray(_encode(calls))
    for where, bit in flips:
        buf[min(int(where * len(buf)), len(buf) - 1)] ^= 1 << bit
    data = bytes(buf[: int(cut * len(buf))] if cut is not None else buf) + extra
    _same(data, calls)


@settings(max_examples=20, deadline=None)
@given(data=st.binary(min_size=0, max_size=300), seed=st.integers(0, 2**31))
def test_random_bytes_give_the_same_symbols_or_errors(data: bytes, seed: int) -> None:
    _same(data, _random_calls(seed, 3000))


def test_flat_table_quantised_by_numpy_gives_the_same_symbols() -> None:
    """A flat table of 3000 symbols rounds every frequency up (11 × 3000 > 2**15): the kernel
    leaves that table to numpy's repair (FALLBACK) and the result is still identical."""
    p = np.ones(3000)
    rng = np.random.default_rng(3)
    kern = rans.numba_kernels()
    assert kern is not None
    x, w = np.full(4, rans.LOW, np.int64), np.zeros(0, np.int64)
    assert kern.decode_table(p, 1, x, w, 0, 0, np.empty(1, np.int64)) == kern.FALLBACK
    calls: Calls = [("t", p, rng.integers(0, 3000, 20_000)), ("t", p, rng.integers(0, 3000, 30))]
    assert "finished" in _same(_encode(calls), calls)


def test_whole_codec_decodes_identically_without_the_kernels(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    depth, rgb = _integer_scene()
    from types import SimpleNamespace

    k = SimpleNamespace(fx=140.0, fy=140.0, cx=80.0, cy=60.0)
    data = encode_organized(depth, rgb, intrinsics=k, max_error=0.001)
    fast = decode(data)
    monkeypatch.setattr(rans, "numba_kernels", lambda: None)
    slow = decode(data)
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])


def test_decoder_falls_back_to_numpy_when_numba_is_missing() -> None:
    """The robot has no numba: the decoder must import, pick the numpy path and decode."""
    code = textwrap.dedent(
        """
        import sys
        class Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "numba":
                    raise ImportError("numba is not installed on the robot")
        sys.meta_path.insert(0, Block())
        import numpy as np
        from lcmtypes.codec import decode, encode, rans
        pts = np.random.default_rng(0).normal(size=(20000, 3))
        got, _ = decode(encode(pts, None, resolution=0.001))
        assert got.shape == (20000, 3) and rans.numba_kernels() is None
        assert "numba" not in sys.modules
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_warm_up_leaves_nothing_to_compile_for_real_payloads() -> None:
    """`rans.warm_up_kernels` (the edge daemon runs it before READY=1, each worker at start)
    reaches every kernel: in a fresh interpreter, decoding organized and octree payloads after
    it adds no compiled signature (nothing is compiled or loaded in the first view)."""
    code = textwrap.dedent(
        """
        from types import SimpleNamespace
        import numpy as np
        from lcmtypes.codec import decode, encode, encode_organized, rans
        from lcmtypes.codec.synthetic import back_project, render
        k = rans.numba_kernels()
        names = ("decode_bits", "decode_lanes", "decode_table")
        count = lambda: [len(getattr(k, n).signatures) for n in names]
        assert count() == [0, 0, 0], count()
        assert rans.warm_up_kernels() is not None
        after = count()
        assert min(after) >= 1, after
        fr = render(0)
        intr = SimpleNamespace(fx=fr.fx, fy=fr.fy, cx=fr.cx, cy=fr.cy)
        decode(encode_organized(fr.depth, fr.color, intrinsics=intr, max_error=1e-3))
        pts, valid = back_project(fr.depth, fr.fx, fr.fy, fr.cx, fr.cy)
        decode(encode(pts[:30000], fr.color[valid][:30000], resolution=2e-3))
        assert count() == after, (after, count())
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
