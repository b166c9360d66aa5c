"""Round trips of the octree point-cloud codec: properties over random clouds and edge cases."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcmtypes.codec import CodecError, decode, encode, stream_sizes
from lcmtypes.codec.synthetic import back_project, render

PROP = settings(max_examples=40, deadline=None)


def _expected(points: npt.NDArray[np.float64], res: float) -> npt.NDArray[np.float64]:
    origin = points.min(axis=0)
    out: npt.NDArray[np.float64] = origin + np.rint((points - origin) / res) * res
    return out


def _sorted_rows(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    return a[np.lexsort(a.T[::-1])]


def _check_round_trip(
    points: npt.NDArray[np.float64], res: float, colors: npt.NDArray[np.uint8] | None = None
) -> None:
    data = encode(points, colors, resolution=res)
    out, out_colors = decode(data)
    assert out.shape == points.shape
    if points.shape[0] == 0:
        return
    exp = _expected(points, res)
    scale = max(1.0, float(np.abs(points).max()))
    tol = 1e-9 * scale
    if colors is None:
        assert out_colors is None
        np.testing.assert_allclose(_sorted_rows(out), _sorted_rows(exp), rtol=0, atol=tol)
    else:
        assert out_colors is not None
        got = np.concatenate([np.rint(out / res), out_colors], axis=1)
        want = np.concatenate([np.rint(exp / res), colors], axis=1)
        np.testing.assert_array_equal(_sorted_rows(got), _sorted_rows(want))
    # the documented guarantee: every input point has its decoded point within half a diagonal
    err = np.linalg.norm(_sorted_rows(exp) - _sorted_rows(out), axis=1).max()
    assert err <= tol
    assert np.linalg.norm(exp - points, axis=1).max() <= res * math.sqrt(3) / 2 + tol


clouds = st.integers(min_value=0, max_value=400).flatmap(
    lambda n: st.tuples(
        st.just(n),
        st.integers(min_value=0, max_value=2**32 - 1),
        st.sampled_from([1e-3, 2.5e-3, 5e-3, 0.02]),
        st.floats(min_value=1e-3, max_value=5.0),
    )
)


@PROP
@given(clouds)
def test_random_clouds_round_trip(args: tuple[int, int, float, float]) -> None:
    n, seed, res, extent = args
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-extent, extent, size=(n, 3))
    _check_round_trip(pts, res)


@PROP
@given(clouds)
def test_random_clouds_with_colour_and_duplicates(args: tuple[int, int, float, float]) -> None:
    n, seed, res, extent = args
    rng = np.random.default_rng(seed)
    base = rng.normal(scale=extent, size=(max(1, n // 4), 3))
    pts = base[rng.integers(0, base.shape[0], size=n)]  # many exact duplicates
    cols = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    _check_round_trip(pts, res, cols)


def test_single_point_and_empty() -> None:
    _check_round_trip(np.array([[0.1, -2.0, 3.0]]), 1e-3, np.array([[1, 2, 3]], dtype=np.uint8))
    out, cols = decode(encode(np.zeros((0, 3))))
    assert out.shape == (0, 3) and cols is None
    out, cols = decode(encode(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.uint8)))
    assert cols is not None and cols.shape == (0, 3)


def test_all_points_in_one_voxel_are_counted() -> None:
    pts = np.tile([[1.0, 2.0, 3.0]], (1000, 1))
    out, _ = decode(encode(pts))
    assert out.shape == (1000, 3)
    np.testing.assert_allclose(out, pts, atol=1e-9)


def test_huge_multiplicity_uses_escape() -> None:
    pts = np.concatenate([np.zeros((70_000, 3)), np.ones((3, 3))])
    out, _ = decode(encode(pts, resolution=0.01))
    assert out.shape == pts.shape
    assert int((out == 0).all(axis=1).sum()) == 70_000


@pytest.mark.parametrize("offset", [1e5, -3e6, 1e7])
def test_extreme_coordinates_with_small_extent(offset: float) -> None:
    rng = np.random.default_rng(1)
    pts = offset + rng.uniform(0, 0.5, size=(300, 3))
    _check_round_trip(pts, 1e-3)


def test_extent_too_large_for_resolution_is_an_error() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [5000.0, 0.0, 0.0]])
    with pytest.raises(CodecError, match="extent"):
        encode(pts, resolution=1e-3)
    out, _ = decode(encode(pts, resolution=0.01))  # 5e5 voxels < 2**21: fine
    assert out.shape == (2, 3)


def test_full_axis_range() -> None:
    pts = np.array([[0.0, 0.0, 0.0], [(2**21 - 1) * 1e-3, 0.5, 2.0]])
    _check_round_trip(pts, 1e-3)


def test_nonfinite_points_rejected_or_dropped_explicitly() -> None:
    pts = np.array([[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0], [0.0, np.inf, 1.0], [0.5, 0.5, 1.0]])
    cols = np.arange(12, dtype=np.uint8).reshape(4, 3)
    with pytest.raises(CodecError, match="non-finite"):
        encode(pts, cols)
    out, out_cols = decode(encode(pts, cols, nonfinite="drop"))
    assert out.shape == (2, 3)
    assert out_cols is not None
    assert sorted(map(tuple, out_cols.tolist())) == [(0, 1, 2), (9, 10, 11)]


def test_voxel_filter_keeps_one_point_per_voxel() -> None:
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 0.01, size=(2000, 3))
    full, _ = decode(encode(pts, resolution=0.005))
    filtered, _ = decode(encode(pts, resolution=0.005, voxel_filter=True))
    assert full.shape[0] == 2000
    assert filtered.shape[0] == np.unique(np.rint(filtered / 0.005), axis=0).shape[0] <= 27


@pytest.mark.parametrize("bits", [1, 4, 6, 8])
def test_colour_bit_depth_bounds_colour_error(bits: int) -> None:
    rng = np.random.default_rng(bits)
    pts = rng.uniform(0, 1, size=(500, 3))
    cols = rng.integers(0, 256, size=(500, 3), dtype=np.uint8)
    data = encode(pts, cols, resolution=1e-4, colour_bits=bits)
    out, out_cols = decode(data)
    assert out_cols is not None
    order_in = np.lexsort(np.rint((pts - pts.min(0)) / 1e-4).T)
    order_out = np.lexsort(np.rint((out - pts.min(0)) / 1e-4).T)
    diff = np.abs(out_cols[order_out].astype(int) - cols[order_in].astype(int))
    assert diff.max() <= (1 << (8 - bits)) // 2


def test_bad_arguments_are_codec_errors() -> None:
    with pytest.raises(CodecError, match="shape"):
        encode(np.zeros((4, 2)))
    with pytest.raises(CodecError, match="resolution"):
        encode(np.zeros((4, 3)), resolution=0.0)
    with pytest.raises(CodecError, match="uint8"):
        encode(np.zeros((4, 3)), np.zeros((4, 3), dtype=np.float32))
    with pytest.raises(CodecError, match="colour_bits"):
        encode(np.zeros((4, 3)), colour_bits=9)
    with pytest.raises(CodecError, match="numeric"):
        encode([["a", "b", "c"]])
    with pytest.raises(CodecError, match="bytes-like"):
        decode(None)  # type: ignore[arg-type]


def test_synthetic_depth_frame_round_trip_and_compresses() -> None:
    frame = render(seed=3, width=160, height=120, f=131.25)
    pts, valid = back_project(frame.depth, frame.fx, frame.fy, frame.cx, frame.cy)
    cols = frame.color[valid]
    res = 2e-3 / math.sqrt(3)
    _check_round_trip(pts, res, cols)
    sizes = stream_sizes(encode(pts, cols, resolution=res))
    # sparse (160×120) frame: still far below raw 3 × 32 bits per point
    assert sizes["geometry"] * 8 / pts.shape[0] < 24.0


def test_codec_imports_nothing_heavy() -> None:
    import subprocess
    import sys

    code = (
        "import sys, lcmtypes.codec; bad = [m for m in sys.modules if m.split('.')[0] in "
        "('open3d', 'sklearn', 'onnxruntime', 'numba', 'scipy', 'firmware_bridge', 'agent', "
        "'edge_server')]; print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stdout + out.stderr
