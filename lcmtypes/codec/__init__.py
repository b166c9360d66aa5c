"""The project's octree point-cloud codec (both the robot and the edge server use it).

    data = encode(points, colors, resolution=0.001)
    points, colors = decode(data)

Geometry is quantised to voxels of edge `resolution` metres; every decoded point lies within
half a voxel diagonal (resolution · √3 / 2) of an input point, and as many points come back as
went in (points sharing a voxel are counted, unless `voxel_filter=True` keeps one per voxel).
Decoded points come in octree (Morton) order, not input order; colours follow their points.
See docs/codec.md for the format, the measurements against Draco and the design.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from lcmtypes.codec import attributes, entropy, grid, morton, octree
from lcmtypes.codec.grid import Pinhole, encode_organized
from lcmtypes.codec.header import (
    FLAG_UNIQUE,
    HEADER_BYTES,
    MAX_DEPTH,
    MAX_RESOLUTION_M,
    MIN_RESOLUTION_M,
    VERSION,
    Header,
    parse,
)
from lcmtypes.errors import CodecError, UnknownVersionError

__all__ = [
    "DEFAULT_MAX_OUTPUT_BYTES",
    "DEFAULT_MAX_POINTS",
    "HEADER_BYTES",
    "VERSION",
    "CodecError",
    "Pinhole",
    "UnknownVersionError",
    "decode",
    "encode",
    "encode_organized",
    "stream_sizes",
]

DEFAULT_MAX_POINTS = 4_000_000  # > 13 full 640×480 frames; a view is one object (≤ 0.3 M)
DEFAULT_MAX_OUTPUT_BYTES = 128 * 1024 * 1024
MAX_ENCODE_POINTS = 2**32 - 1

F64 = npt.NDArray[np.float64]
U8 = npt.NDArray[np.uint8]


def _check_inputs(
    points: npt.ArrayLike, colors: npt.ArrayLike | None, nonfinite: str
) -> tuple[F64, U8 | None]:
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CodecError(f"points are not a numeric array: {exc}") from exc
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CodecError(f"points must be an (N, 3) array, got shape {pts.shape}")
    cols: U8 | None = None
    if colors is not None:
        c = np.asarray(colors)
        if c.shape != pts.shape:
            raise CodecError(f"colors must be (N, 3) like points {pts.shape}, got {c.shape}")
        if c.dtype != np.uint8:
            raise CodecError(f"colors must be uint8, got {c.dtype}")
        cols = c
    if not np.isfinite(pts).all():  # (a whole-array test is ~10× faster than per row)
        finite = np.isfinite(pts).all(axis=1)
        bad = np.flatnonzero(~finite)
        if nonfinite != "drop":
            raise CodecError(
                f"{bad.shape[0]} non-finite points (first at index {int(bad[0])}); pass "
                "nonfinite='drop' to drop them"
            )
        pts = pts[finite]
        cols = None if cols is None else cols[finite]
    if pts.shape[0] > MAX_ENCODE_POINTS:
        raise CodecError(f"{pts.shape[0]} points exceed the format's limit {MAX_ENCODE_POINTS}")
    return pts, cols


def encode(
    points: npt.ArrayLike,
    colors: npt.ArrayLike | None = None,
    *,
    resolution: float = 1e-3,
    colour_bits: int = 8,
    nonfinite: Literal["reject", "drop"] = "reject",
    voxel_filter: bool = False,
) -> bytes:
    """Compress (N, 3) points in metres (and optional (N, 3) uint8 RGB colours).

    resolution: voxel edge in metres, 1e-5..1.0 (default 1 mm).
    colour_bits: bits kept per colour channel, 1..8 (8 = lossless colour).
    nonfinite: 'reject' (default) raises CodecError on NaN/inf points; 'drop' removes them.
    voxel_filter: keep one point (the first in Morton order) per voxel instead of counting them.
    """
    if not (MIN_RESOLUTION_M <= resolution <= MAX_RESOLUTION_M):
        raise CodecError(
            f"resolution {resolution!r} m outside {MIN_RESOLUTION_M}..{MAX_RESOLUTION_M}"
        )
    if not 1 <= colour_bits <= 8:
        raise CodecError(f"colour_bits {colour_bits} outside 1..8")
    pts, cols = _check_inputs(points, colors, nonfinite)
    n = pts.shape[0]
    bits = 0 if cols is None else colour_bits
    if n == 0:
        head = Header(FLAG_UNIQUE, bits, 0, resolution, (0.0, 0.0, 0.0), 0, 0, 0, 0)
        return head.pack(b"") + b""
    origin = np.array([pts[:, i].min() for i in range(3)])  # per column: axis-0 min is slow
    q = np.rint((pts - origin) / resolution).astype(np.int64)
    depth = int(q.max()).bit_length()
    if depth > MAX_DEPTH:
        extent = float((pts.max(axis=0) - origin).max())
        raise CodecError(
            f"cloud extent {extent:.6g} m is over 2**{MAX_DEPTH} voxels at resolution "
            f"{resolution} m; use a coarser resolution"
        )
    codes = morton.encode(q)
    order = np.argsort(codes)
    codes = codes[order]
    new = np.empty(n, dtype=np.bool_)
    new[0] = True
    np.not_equal(codes[1:], codes[:-1], out=new[1:])
    starts = np.flatnonzero(new)
    voxels = codes[starts]
    counts = np.diff(np.append(starts, n))
    if voxel_filter:
        order, codes, counts = order[starts], voxels, np.ones_like(counts)
    unique = bool((counts == 1).all())
    genc = entropy.Encoder()
    siblings = octree.encode_levels(genc, octree.build_levels(voxels, depth))
    if not unique:
        centres = origin + morton.decode(voxels) * resolution
        mctx = attributes.multiplicity_contexts(siblings, centres)
        attributes.encode_multiplicity(genc, counts, mctx)
    geom = genc.finish()
    colour = b""
    if cols is not None:
        cenc = entropy.Encoder()
        attributes.encode_colour(cenc, cols[order], codes, bits)
        colour = cenc.finish()
    head = Header(
        flags=FLAG_UNIQUE if unique else 0,
        colour_bits=bits,
        depth=depth,
        resolution=float(resolution),
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        n_points=int(counts.sum()),
        n_voxels=int(voxels.shape[0]),
        geom_bytes=len(geom),
        colour_bytes=len(colour),
    )
    body = geom + colour
    return head.pack(body) + body


def decode(
    data: bytes,
    *,
    max_points: int = DEFAULT_MAX_POINTS,
    max_output_bytes: int = DEFAULT_MAX_OUTPUT_BYTES,
    colours: bool = True,
) -> tuple[F64, U8 | None]:
    """Decompress to ((N, 3) float64 points in metres, (N, 3) uint8 colours or None).

    colours=False skips the colour stream (None comes back): the edge's recogniser reads shape
    only, and the colour stream was a third of its per-view time (docs/scale.md). The checksum
    still covers the whole body.

    Raises CodecError for anything malformed: unknown version, truncation, bad checksum,
    inconsistent counts, or claims over `max_points` / `max_output_bytes`.
    """
    try:
        raw = bytes(data)
    except TypeError as exc:
        raise CodecError(f"payload is not bytes-like: {type(data).__name__}") from exc
    head, body = parse(raw, max_points=max_points, max_output_bytes=max_output_bytes)
    if head.n_points == 0:
        empty = np.zeros((0, 3), dtype=np.float64)
        return empty, (np.zeros((0, 3), dtype=np.uint8) if head.colour_bits else None)
    if head.grid is not None:
        return grid.decode_grid(head, body, colours=colours)
    split = head.geom_bytes
    gdec = entropy.Decoder(body[:split])
    voxels, siblings = octree.decode_levels(gdec, head.depth, head.n_voxels)
    origin = np.asarray(head.origin, dtype=np.float64)
    points = origin + morton.decode(voxels) * head.resolution
    if head.flags & FLAG_UNIQUE:
        codes = voxels
    else:
        mctx = attributes.multiplicity_contexts(siblings, points)
        counts = attributes.decode_multiplicity(gdec, mctx, head.n_points)
        codes = np.repeat(voxels, counts)
        points = np.repeat(points, counts, axis=0)
    gdec.finish()
    if head.colour_bits == 0 or not colours:
        return points, None
    if head.colour_bytes == 0:
        raise CodecError("colour stream missing")
    cdec = entropy.Decoder(body[split:])
    try:
        rgb = attributes.decode_colour(cdec, codes, head.colour_bits)
        cdec.finish()
    except CodecError:
        raise
    except Exception as exc:
        raise CodecError(f"colour stream is corrupt: {exc}") from exc
    return points, rgb


def stream_sizes(data: bytes) -> dict[str, int]:
    """Bytes of header + geometry and of colour in an encoded payload (for benchmarks)."""
    head, _ = parse(bytes(data), max_points=2**32, max_output_bytes=2**62)
    head_bytes = len(data) - (head.geom_bytes + head.colour_bytes)
    return {"geometry": head_bytes + head.geom_bytes, "colour": head.colour_bytes}
