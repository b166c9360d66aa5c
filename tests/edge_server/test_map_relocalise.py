"""Re-localising a repeated mission on known objects (issue 18): a drift of 0.35 m and 8°
between missions, two objects moved by ~1 m, one removed, 1 cm noise: the fit recovers the
drift from the unmoved objects alone, and the moved ones are left out."""

from __future__ import annotations

import math

import numpy as np
import pytest

from edge_server.errors import MapError
from edge_server.map.relocalise import Rigid2D, relocalise, rigid_fit

KNOWN = np.array(
    [[1.9, 0.2], [-1.0, 2.0], [2.5, 2.4], [0.4, -1.8], [-2.2, -0.9], [3.1, -1.2], [0.0, 3.3],
     [-2.8, 1.6]]
)  # fmt: skip


def test_rigid_fit_is_exact_on_clean_points() -> None:
    t = Rigid2D(0.3, -0.2, math.radians(12.0))
    got = rigid_fit(KNOWN, t.apply(KNOWN))
    assert got.tx == pytest.approx(0.3) and got.ty == pytest.approx(-0.2)
    assert got.theta == pytest.approx(math.radians(12.0))
    with pytest.raises(MapError):
        rigid_fit(KNOWN[:1], KNOWN[:1])


def test_drift_recovered_with_moved_and_removed_objects() -> None:
    rng = np.random.default_rng(3)
    world = KNOWN.copy()
    world[2] += (-0.9, 0.5)  # moved
    world[5] += (0.2, 1.1)  # moved
    world = np.delete(world, 6, axis=0)  # removed
    drift = Rigid2D(0.25, -0.25, math.radians(8.0))  # map -> the second mission's odometry
    seen = drift.apply(world) + rng.normal(0.0, 0.01, world.shape)
    seen = seen[rng.permutation(len(seen))]  # no order to lean on
    r = relocalise(seen, KNOWN)
    assert r is not None
    # the correction undoes the drift: map -> odom -> map is the identity
    back = r.transform.apply(drift.apply(KNOWN))
    assert np.abs(back - KNOWN).max() < 0.03
    assert len(r.inliers) == 5  # the 5 unmoved objects; moved and removed ones are not
    assert r.error_before_m > 0.3 and r.error_after_m < 0.02
    print(
        f"drift before correction {r.error_before_m:.3f} m, after {r.error_after_m:.3f} m "
        f"(theta {math.degrees(r.transform.theta):.2f} deg)"
    )


def test_no_agreement_is_none_and_bad_input_is_a_map_error() -> None:
    assert relocalise(KNOWN[:1], KNOWN) is None
    rng = np.random.default_rng(0)
    assert relocalise(rng.uniform(-20, 20, (4, 2)), KNOWN, min_inliers=4) is None
    with pytest.raises(MapError):
        relocalise(np.array([[math.nan, 0.0], [1.0, 1.0]]), KNOWN)


def test_vanished_only_where_the_place_was_in_view() -> None:
    from edge_server.map.relocalise import in_view, vanished

    known = np.array([[2.0, 0.0], [0.0, 2.0], [-2.0, 0.0]])
    seen = np.array([[2.05, 0.02]])  # only the first is still there
    facing_x = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.05)]  # two frames looking along +x
    assert in_view(known, facing_x[0]).tolist() == [True, False, False]
    assert vanished(known, seen, facing_x, "2") == []  # the others' places were never in view
    turned = [*facing_x, (0.0, 0.0, math.pi / 2), (0.0, 0.0, math.pi / 2 + 0.1)]
    gone = vanished(known, seen, turned, "2")
    assert [i for i, _ in gone] == [1]
    assert "not seen at its place in mission 2 while its place was in view" in gone[0][1]
