"""Organized (pixel-grid) mode: error bound, masks, colour, edge cases and hostile payloads."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import numpy.typing as npt
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lcmtypes.codec import CodecError, decode, encode_organized, stream_sizes
from lcmtypes.codec.header import HEADER_BYTES
from lcmtypes.codec.synthetic import back_project, render

K = SimpleNamespace(fx=131.25, fy=131.25, cx=79.5, cy=59.5)
FRAME = render(seed=5, width=160, height=120, f=131.25)


def _reference(depth: npt.NDArray[np.floating], mask: npt.NDArray[np.bool_] | None) -> np.ndarray:
    d = np.where(mask, depth, 0) if mask is not None else depth
    return back_project(d, K.fx, K.fy, K.cx, K.cy)[0]


@pytest.mark.parametrize("coding", ["inverse", "linear"])
@pytest.mark.parametrize("max_error", [1e-3, 5e-3, 0.02])
def test_frame_round_trip_within_error(coding: str, max_error: float) -> None:
    data = encode_organized(
        FRAME.depth,
        FRAME.color,
        intrinsics=K,
        max_error=max_error,
        depth_coding=coding,  # type: ignore[arg-type]
    )
    pts, cols = decode(data)
    ref = _reference(FRAME.depth, None)
    assert pts.shape == ref.shape
    assert np.linalg.norm(pts - ref, axis=1).max() <= max_error
    assert cols is not None
    np.testing.assert_array_equal(cols, FRAME.color[FRAME.depth > 0])


def test_object_mask_and_colour_bits() -> None:
    mask = FRAME.ids == 1
    data = encode_organized(FRAME.depth, FRAME.color, intrinsics=K, mask=mask, colour_bits=5)
    pts, cols = decode(data)
    sel = mask & (FRAME.depth > 0)
    assert pts.shape[0] == int(sel.sum()) > 0
    assert np.linalg.norm(pts - _reference(FRAME.depth, mask), axis=1).max() <= 1e-3
    assert cols is not None
    assert np.abs(cols.astype(int) - FRAME.color[sel].astype(int)).max() <= 4
    whole = stream_sizes(encode_organized(FRAME.depth, None, intrinsics=K))
    part = stream_sizes(encode_organized(FRAME.depth, None, intrinsics=K, mask=mask))
    assert part["geometry"] < whole["geometry"]


def test_shape_only_decode_skips_colour_and_keeps_the_points() -> None:
    """The edge decodes shape only (colours=False): the same points, no colour, for both the
    organized and the octree codecs; the checksum still guards the skipped colour bytes."""
    from lcmtypes.codec import encode

    mask = FRAME.ids == 1
    organized = encode_organized(FRAME.depth, FRAME.color, intrinsics=K, mask=mask, colour_bits=5)
    sel = mask & (FRAME.depth > 0)
    octree = encode(_reference(FRAME.depth, mask), FRAME.color[sel], resolution=0.002)
    for data in (organized, octree):
        pts, cols = decode(data)
        shape, none = decode(data, colours=False)
        assert cols is not None and none is None
        assert np.array_equal(pts, shape)
        bad = bytearray(data)
        bad[-1] ^= 0xFF  # the last byte is colour: skipped, still refused by the checksum
        with pytest.raises(CodecError):
            decode(bytes(bad), colours=False)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(min_value=0, max_value=2**31),
    h=st.integers(min_value=1, max_value=40),
    w=st.integers(min_value=1, max_value=40),
    fill=st.floats(min_value=0.0, max_value=1.0),
    coding=st.sampled_from(["inverse", "linear", "lattice", "auto"]),
    on_lattice=st.booleans(),
)
def test_random_depth_images(
    seed: int, h: int, w: int, fill: float, coding: str, on_lattice: bool
) -> None:
    rng = np.random.default_rng(seed)
    depth = rng.uniform(0.3, 6.0, size=(h, w)) * (rng.random((h, w)) < fill)
    depth[rng.random((h, w)) < 0.1] = 0.0
    if on_lattice:  # random depths as a disparity sensor reports them
        depth = _on_lattice(depth, subpixel=int(rng.integers(1, 17))).astype(np.float64)
    colour = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    k = SimpleNamespace(fx=50.0, fy=55.0, cx=w / 2, cy=h / 2)
    data = encode_organized(depth, colour, intrinsics=k, max_error=2e-3, depth_coding=coding)  # type: ignore[arg-type]
    pts, cols = decode(data)
    ref = back_project(depth, k.fx, k.fy, k.cx, k.cy)[0]
    assert pts.shape == ref.shape
    if ref.shape[0]:
        assert np.linalg.norm(pts - ref, axis=1).max() <= 2e-3
    assert cols is not None
    np.testing.assert_array_equal(cols, colour[depth > 0])


def test_empty_and_single_pixel() -> None:
    pts, cols = decode(encode_organized(np.zeros((4, 5)), intrinsics=K))
    assert pts.shape == (0, 3) and cols is None
    depth = np.zeros((4, 5))
    depth[2, 3] = 1.234
    pts, _ = decode(encode_organized(depth, intrinsics=K, max_error=1e-4))
    assert pts.shape == (1, 3) and abs(pts[0, 2] - 1.234) < 1e-4


def test_bad_inputs() -> None:
    depth = FRAME.depth.astype(np.float64).copy()
    depth[3, 3] = np.nan
    with pytest.raises(CodecError, match="non-finite"):
        encode_organized(depth, intrinsics=K)
    pts, _ = decode(encode_organized(depth, intrinsics=K, nonfinite="drop"))
    assert pts.shape[0] == int((np.nan_to_num(depth) > 0).sum())
    with pytest.raises(CodecError, match="negative"):
        encode_organized(-np.ones((3, 3)), intrinsics=K)
    with pytest.raises(CodecError, match="mask shape"):
        encode_organized(FRAME.depth, intrinsics=K, mask=np.ones((2, 2), bool))
    with pytest.raises(CodecError, match="colors"):
        encode_organized(FRAME.depth, FRAME.color[:, :, :2], intrinsics=K)
    with pytest.raises(CodecError, match="intrinsics"):
        encode_organized(FRAME.depth, intrinsics=SimpleNamespace(fx=0.0, fy=1.0, cx=0.0, cy=0.0))


GOOD = encode_organized(FRAME.depth, FRAME.color, intrinsics=K, mask=FRAME.ids > 0)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**31), n=st.integers(min_value=1, max_value=8))
@pytest.mark.timeout(120)
def test_fuzz_organized_payloads(seed: int, n: int) -> None:
    import zlib

    rng = np.random.default_rng(seed)
    buf = bytearray(GOOD)
    for _ in range(n):
        pos = int(rng.integers(0, len(buf)))
        buf[pos] = int(rng.integers(0, 256))
    if seed % 2:  # fix the checksum so the inner decoder sees the damage
        body_at = HEADER_BYTES + 44
        buf[56:60] = zlib.crc32(bytes(buf[body_at:])).to_bytes(4, "little")
    if seed % 3 == 0:
        buf = buf[: int(rng.integers(0, len(buf)))]
    try:
        pts, _ = decode(bytes(buf), max_points=100_000)
        assert pts.shape[0] <= 100_000
    except CodecError as exc:
        assert str(exc)


def test_grid_box_is_capped_by_output_bytes() -> None:
    depth = np.zeros((120, 160))
    depth[0, 0] = depth[119, 159] = 1.0  # two points, a 19 200-pixel box
    data = encode_organized(depth, None, intrinsics=K)
    with pytest.raises(CodecError, match="pixel box needs"):
        decode(data, max_output_bytes=100_000)
    pts, _ = decode(data)
    assert pts.shape[0] == 2


def test_auto_depth_coding_keeps_the_smaller() -> None:
    mask = FRAME.ids > 0
    sizes = {
        c: len(encode_organized(FRAME.depth, None, intrinsics=K, mask=mask, max_error=5e-3,
                                depth_coding=c))
        for c in ("auto", "inverse", "linear")
    }  # fmt: skip
    assert sizes["auto"] == min(sizes["inverse"], sizes["linear"])


FB = 39.375  # focal length × baseline, px·m (a Kinect-like disparity sensor)


def _on_lattice(depth: npt.NDArray[np.floating], subpixel: int = 8) -> npt.NDArray[np.float32]:
    """`depth` as a disparity sensor reports it: disparity fb/z rounded to 1/subpixel px."""
    d = np.where(depth > 0, FB / np.where(depth > 0, depth, 1.0), 0.0)
    k = np.rint(d * subpixel)
    return np.where(k > 0, FB / np.maximum(k, 1) * subpixel, 0.0).astype(np.float32)


LATTICE_DEPTH = _on_lattice(FRAME.depth)


@pytest.mark.parametrize("max_error", [1e-3, 5e-3, 0.05])
def test_lattice_depth_round_trip_and_is_smaller(max_error: float) -> None:
    from lcmtypes.codec.header import FLAG_LATTICE

    data = encode_organized(LATTICE_DEPTH, FRAME.color, intrinsics=K, max_error=max_error)
    assert data[5] & FLAG_LATTICE  # auto found the lattice
    pts, cols = decode(data)
    ref = _reference(LATTICE_DEPTH, None)
    assert pts.shape == ref.shape
    assert np.linalg.norm(pts - ref, axis=1).max() <= max_error
    assert cols is not None
    np.testing.assert_array_equal(cols, FRAME.color[LATTICE_DEPTH > 0])
    inverse = encode_organized(
        LATTICE_DEPTH, None, intrinsics=K, max_error=max_error, depth_coding="inverse"
    )
    lattice = encode_organized(
        LATTICE_DEPTH, None, intrinsics=K, max_error=max_error, depth_coding="lattice"
    )
    assert len(lattice) < len(inverse)


def test_lattice_falls_back_when_depth_is_off_the_lattice() -> None:
    from lcmtypes.codec.header import FLAG_INVERSE, FLAG_LATTICE

    off = LATTICE_DEPTH.copy()
    off[60, 80] *= 1.0003  # one pixel off its terrace
    data = encode_organized(off, None, intrinsics=K, max_error=1e-3, depth_coding="lattice")
    assert not data[5] & FLAG_LATTICE and data[5] & FLAG_INVERSE
    pts, _ = decode(data)
    assert np.linalg.norm(pts - _reference(off, None), axis=1).max() <= 1e-3
    # the synthetic frame's depth (1 mm z steps) is no disparity lattice either
    assert not encode_organized(FRAME.depth, None, intrinsics=K)[5] & FLAG_LATTICE


def _rewrite(data: bytes, **changes: float | int) -> bytes:
    import struct
    import zlib

    fmt = struct.Struct("<4sBBBBd3dIIIIII")
    names = ["magic", "version", "flags", "colour_bits", "depth", "resolution", "w0", "s", "tc"]
    names += ["n_points", "n_voxels", "geom_bytes", "colour_bytes", "crc", "reserved"]
    fields = dict(zip(names, fmt.unpack_from(data), strict=True))
    fields.update(changes)
    body = data[HEADER_BYTES + 44 :]
    fields["crc"] = zlib.crc32(body)
    return fmt.pack(*fields.values()) + data[HEADER_BYTES : HEADER_BYTES + 44] + body


LATTICE_GOOD = encode_organized(LATTICE_DEPTH, FRAME.color, intrinsics=K, max_error=5e-3)


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"w0": 0.0}, "bad depth lattice"),
        ({"s": -1e-3}, "bad depth lattice"),
        ({"tc": 0.0}, "bad depth lattice"),
        ({"tc": 2.5}, "bad depth lattice"),
        ({"tc": 2.0**30}, "bad depth lattice"),
        ({"flags": 0x02 | 0x04 | 0x08}, "lattice flag"),
        ({"flags": 0x08, "w0": 0.0, "s": 0.0, "tc": 0.0}, "lattice flag"),
        ({"resolution": 0.5, "tc": 1.0}, "depth units beyond the camera"),
    ],
)
def test_malformed_lattice_headers_are_codec_errors(
    changes: dict[str, float | int], message: str
) -> None:
    decode(_rewrite(LATTICE_GOOD))  # the rewrite itself keeps a good payload good
    with pytest.raises(CodecError, match=message):
        decode(_rewrite(LATTICE_GOOD, **changes))


@pytest.mark.parametrize(
    ("head", "message"),
    [
        ([2 * 256 + 5, 256, 0, 0, 0], "inter-channel factors"),
        ([256, 256, 0, 3, 0], "unknown prediction kernels"),
    ],
)
def test_bad_colour_stream_head_is_a_codec_error(head: list[int], message: str) -> None:
    from lcmtypes.codec import entropy
    from lcmtypes.codec.colour_grid import ALPHA_MAX, decode_colour
    from lcmtypes.codec.organized import passes

    assert ALPHA_MAX == 256
    enc = entropy.Encoder()
    entropy.encode_raw(enc, np.array(head))
    dec = entropy.Decoder(enc.finish())
    with pytest.raises(CodecError, match=message):
        decode_colour(dec, (4, 4), passes(np.ones((4, 4), bool)), 8)


def test_colour_kernels_follow_the_data() -> None:
    """Noisy planes pick the smoothing kernel, noise-free ones a sharper one; each kernel
    round-trips (the choice is in the stream)."""
    from lcmtypes.codec import colour_grid
    from lcmtypes.codec.organized import passes

    rng = np.random.default_rng(3)
    h, w = 64, 64
    yy, xx = np.mgrid[0:h, 0:w]
    smooth = 120 + 60 * np.sin(xx / 3.0 + yy / 5.0)  # sharp-ish noise-free texture
    noisy = np.clip(128 + rng.normal(0, 6, (h, w)), 0, 255)
    rgb = np.stack([smooth, noisy, smooth], axis=-1).astype(np.uint8)
    geo = passes(np.ones((h, w), bool))
    kernels = colour_grid._choose_kernels(colour_grid.colour_planes(rgb, 8), geo, 256)
    assert kernels[2] == 1  # G (pure noise here) is predicted by the smoothing mean
    depth = np.full((h, w), 1.0)
    k = SimpleNamespace(fx=60.0, fy=60.0, cx=32.0, cy=32.0)
    _, cols = decode(encode_organized(depth, rgb, intrinsics=k))
    assert cols is not None
    np.testing.assert_array_equal(cols, rgb.reshape(-1, 3))


@pytest.mark.parametrize("bits", [1, 4, 8])
def test_inter_channel_prediction_round_trips_any_colours(bits: int) -> None:
    rng = np.random.default_rng(bits)
    shade = rng.uniform(0.2, 1.0, FRAME.depth.shape)[..., None]
    albedo = np.array([0.9, 0.4, 0.7])
    noise = rng.normal(0, 3, FRAME.depth.shape)[..., None]
    rgb = np.clip(albedo * shade * 255 + noise, 0, 255).astype(np.uint8)
    rgb[:10] = rng.integers(0, 256, (10, *rgb.shape[1:]), dtype=np.uint8)  # and pure noise
    data = encode_organized(LATTICE_DEPTH, rgb, intrinsics=K, colour_bits=bits)
    _, cols = decode(data)
    assert cols is not None
    kept = rgb[LATTICE_DEPTH > 0].astype(int)
    assert np.abs(cols.astype(int) - kept).max() <= (1 << (8 - bits)) // 2


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**31), n=st.integers(min_value=1, max_value=8))
@pytest.mark.timeout(120)
def test_fuzz_lattice_payloads(seed: int, n: int) -> None:
    import zlib

    rng = np.random.default_rng(seed)
    buf = bytearray(LATTICE_GOOD)
    for _ in range(n):
        pos = int(rng.integers(HEADER_BYTES + 44 if seed % 4 else 0, len(buf)))
        buf[pos] = int(rng.integers(0, 256))
    body_at = HEADER_BYTES + 44
    buf[56:60] = zlib.crc32(bytes(buf[body_at:])).to_bytes(4, "little")
    try:
        pts, _ = decode(bytes(buf), max_points=100_000)
        assert pts.shape[0] <= 100_000 and np.isfinite(pts).all()
    except CodecError as exc:
        assert str(exc)
