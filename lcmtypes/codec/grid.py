"""Organized-mode API: encode a depth image's cloud on its pixel grid, decode it back.

The plane coders live in organized.py (mask, depth) and colour_grid.py (colour); the depth
quantisers (lattice, inverse, linear — always within `max_error` of each pixel's
back-projection) in quantise.py. This module picks the quantiser and the bounding box and
assembles the payload. See docs/codec.md.
"""

from __future__ import annotations

from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from lcmtypes.codec import colour_grid, entropy, organized, quantise
from lcmtypes.codec.header import (
    FLAG_INVERSE,
    FLAG_LATTICE,
    FLAG_ORGANIZED,
    MAX_GRID_PIXELS,
    MAX_RESOLUTION_M,
    MIN_RESOLUTION_M,
    Grid,
    Header,
)
from lcmtypes.errors import CodecError

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]
AUTO_MAX_POINTS = 100_000  # 'auto': estimate both depth codings up to this many points
AUTO_CLEAR_MARGIN = 1.08  # ... and code both only when the estimates are within 8 %


class Pinhole(Protocol):
    """Pinhole intrinsics in pixels (firmware_bridge.camera.Intrinsics satisfies it)."""

    @property
    def fx(self) -> float: ...
    @property
    def fy(self) -> float: ...
    @property
    def cx(self) -> float: ...
    @property
    def cy(self) -> float: ...


def encode_organized(
    depth: npt.ArrayLike,
    colors: npt.ArrayLike | None = None,
    *,
    intrinsics: Pinhole,
    mask: npt.ArrayLike | None = None,
    max_error: float = 1e-3,
    colour_bits: int = 8,
    nonfinite: Literal["reject", "drop"] = "reject",
    depth_coding: Literal["auto", "inverse", "linear", "lattice"] = "auto",
) -> bytes:
    """Compress the cloud of a depth image on its pixel grid (organized mode).

    depth: (H, W) metres along the optical axis, 0 = invalid (negative is an error).
    colors: optional (H, W, 3) uint8 RGB image registered with the depth.
    mask: optional (H, W) bool, the pixels to keep (e.g. one object's segment).
    max_error: bound on the distance, metres, between a decoded point and the back-projection
      (x = (u − cx)/fx · z, y = (v − cy)/fy · z, z) of its pixel; 1e-5..1.0.
    depth_coding: 'inverse' quantises 1/z uniformly (structured-light and stereo sensors measure
      disparity, so their noise and quantisation are uniform in 1/z; the step still keeps every
      point within max_error), 'linear' quantises z uniformly (better when the budget is coarser
      than the sensor's depth steps, e.g. close objects at 5 mm), 'lattice' codes depth that
      lies on a disparity lattice (1/z = w0 + k·s, detected from the data) as the lattice index
      where a terrace is deeper than the budget's step and as uniform z steps nearer (falls
      back to 'inverse' if the depth is not on a lattice); 'auto' uses 'lattice' when the depth
      is on one, else estimates the inverse and linear codings' sizes and keeps the smaller
      (clouds over AUTO_MAX_POINTS: inverse).
    decode() returns the points of the kept valid pixels in raster order, in the camera frame.
    """
    if not (MIN_RESOLUTION_M <= max_error <= MAX_RESOLUTION_M):
        raise CodecError(
            f"max_error {max_error!r} m outside {MIN_RESOLUTION_M}..{MAX_RESOLUTION_M}"
        )
    if not 1 <= colour_bits <= 8:
        raise CodecError(f"colour_bits {colour_bits} outside 1..8")
    try:
        z = np.asarray(depth)
        if z.dtype not in (np.float32, np.float64):  # a float32 image is checked as it is
            z = z.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise CodecError(f"depth is not a numeric array: {exc}") from exc
    if z.ndim != 2 or z.shape[0] > 65535 or z.shape[1] > 65535:
        raise CodecError(f"depth must be an (H, W) image, got shape {z.shape}")
    finite = np.isfinite(z)
    if not finite.all():
        if nonfinite != "drop":
            bad = int((~finite).sum())
            raise CodecError(f"{bad} non-finite depth pixels; pass nonfinite='drop'")
        z = np.where(finite, z, 0.0)
    if (z < 0).any():
        raise CodecError("negative depth values")
    valid = z > 0
    if mask is not None:
        m = np.asarray(mask, dtype=np.bool_)
        if m.shape != z.shape:
            raise CodecError(f"mask shape {m.shape} differs from depth {z.shape}")
        valid &= m
    cols: U8 | None = None
    if colors is not None:
        cols = np.asarray(colors)
        if cols.shape != (*z.shape, 3) or cols.dtype != np.uint8:
            raise CodecError(f"colors must be (H, W, 3) uint8, got {cols.shape} {cols.dtype}")
    bits = 0 if cols is None else colour_bits
    fx, fy, cx, cy = (float(intrinsics.fx), float(intrinsics.fy), float(intrinsics.cx),
                      float(intrinsics.cy))  # fmt: skip
    if not all(np.isfinite([fx, fy, cx, cy])) or min(fx, fy) <= 0:
        raise CodecError(f"bad intrinsics fx={fx} fy={fy} cx={cx} cy={cy}")
    rows = np.flatnonzero(valid.any(axis=1))
    colsx = np.flatnonzero(valid.any(axis=0))
    if rows.shape[0] == 0:
        grid = Grid(z.shape[1], z.shape[0], 0, 0, 0, 0, fx, fy, cx, cy)
        head = Header(FLAG_ORGANIZED, bits, 0, max_error, (0.0, 0.0, 0.0), 0, 0, 0, 0, grid)
        return head.pack(b"")
    v0, v1, u0, u1 = int(rows[0]), int(rows[-1]) + 1, int(colsx[0]), int(colsx[-1]) + 1
    if (v1 - v0) * (u1 - u0) > MAX_GRID_PIXELS:
        raise CodecError(f"bounding box {(u1 - u0)}x{(v1 - v0)} over {MAX_GRID_PIXELS} pixels")
    crop = valid[v0:v1, u0:u1]
    vv, uu = np.nonzero(crop)
    ray = np.sqrt(((uu + u0 - cx) / fx) ** 2 + ((vv + v0 - cy) / fy) ** 2 + 1.0)
    zc = z[v0:v1, u0:u1][crop].astype(np.float64)
    geo = organized.passes(crop)
    choices = []
    candidates = _candidates(zc, ray, max_error, depth_coding)
    for scale, units in candidates:
        zq = np.zeros(crop.shape, dtype=np.int64)
        zq[crop] = units
        cost = organized.depth_bits(zq, geo, scale) if len(candidates) > 1 else 0.0
        choices.append((cost, zq, scale))
    choices.sort(key=lambda c: c[0])
    if len(choices) > 1 and choices[1][0] > AUTO_CLEAR_MARGIN * choices[0][0]:
        choices = choices[:1]  # the estimate is clear: code only the winner
    choices = choices[:2]
    best: tuple[bytes, quantise.DepthScale] | None = None
    for _, zq, scale in choices:  # close call: code both, keep the smaller
        genc = entropy.Encoder()
        organized.encode_mask(genc, crop)
        organized.encode_depth(genc, zq, geo, scale)
        stream = genc.finish()
        if best is None or len(stream) < len(best[0]):
            best = (stream, scale)
    assert best is not None
    geom, scale = best
    colour = b""
    if cols is not None:
        cenc = entropy.Encoder()
        planes = colour_grid.colour_planes(cols[v0:v1, u0:u1], bits)
        colour_grid.encode_colour(cenc, planes, geo, bits)
        colour = cenc.finish()
    n = int(crop.sum())
    grid = Grid(z.shape[1], z.shape[0], u0, v0, u1 - u0, v1 - v0, fx, fy, cx, cy)
    flags = FLAG_ORGANIZED | (FLAG_INVERSE if scale.inverse else 0)
    origin = (0.0, 0.0, 0.0)
    if scale.lattice is not None:
        flags |= FLAG_LATTICE
        origin = (scale.lattice[0], scale.lattice[1], float(scale.lattice[2]))
    head = Header(flags, bits, 0, scale.step, origin, n, n, len(geom),
                  len(colour), grid)  # fmt: skip
    body = geom + colour
    return head.pack(body) + body


def _candidates(
    z: F64, ray: F64, max_error: float, coding: str
) -> list[tuple[quantise.DepthScale, npt.NDArray[np.int64]]]:
    """The depth quantisations to consider for `coding` (see encode_organized)."""
    out = []
    if coding in ("auto", "lattice"):
        lat = quantise.find_lattice(z)
        got = None if lat is None else quantise.quantise_lattice(z, ray, max_error, lat)
        if got is not None:  # within ~1 % of the best of all codings on every bench input
            return [got]
    if coding in ("auto", "lattice", "inverse"):
        out.append(quantise.quantise_uniform(z, ray, max_error, True))
        if coding != "auto" or z.shape[0] > AUTO_MAX_POINTS:
            return out  # full frames: inverse (a disparity sensor's natural unit)
    out.append(quantise.quantise_uniform(z, ray, max_error, False))
    return out


def decode_grid(head: Header, body: memoryview, colours: bool = True) -> tuple[F64, U8 | None]:
    """Decode the body of an organized payload whose header `head` is already validated
    (colours=False: the geometry only)."""
    g = head.grid
    assert g is not None
    split = head.geom_bytes
    gdec = entropy.Decoder(body[:split])
    crop = organized.decode_mask(gdec, (g.hc, g.wc), head.n_points)
    geo = organized.passes(crop)
    lattice = None
    if head.flags & FLAG_LATTICE:
        lattice = (head.origin[0], head.origin[1], int(head.origin[2]))
    scale = quantise.DepthScale(head.resolution, bool(head.flags & FLAG_INVERSE), lattice)
    zq = organized.decode_depth(gdec, crop.shape, geo, scale)
    gdec.finish()
    vv, uu = np.nonzero(crop)
    z = scale.depth(zq[crop])
    points = np.empty((z.shape[0], 3), dtype=np.float64)
    xs = (np.arange(g.wc) + (g.u0 - g.cx)) / g.fx  # ray slopes per column and row
    ys = (np.arange(g.hc) + (g.v0 - g.cy)) / g.fy
    np.multiply(xs[uu], z, out=points[:, 0])
    np.multiply(ys[vv], z, out=points[:, 1])
    points[:, 2] = z
    if head.colour_bits == 0 or not colours:
        return points, None
    if head.colour_bytes == 0:
        raise CodecError("colour stream missing")
    cdec = entropy.Decoder(body[split:])
    bits = head.colour_bits
    shift = 8 - bits
    half = (1 << shift) >> 1
    rgb = np.empty((points.shape[0], 3), dtype=np.uint8)
    planes = [p[crop] for p in colour_grid.decode_colour(cdec, crop.shape, geo, bits)]
    cdec.finish()
    for c, channel in enumerate(colour_grid.channels_from_planes(planes, bits)):
        rgb[:, c] = (channel << shift) | half
    return points, rgb
