"""Two edges of one site sharing the map store (one SQLite file on one host): one map.

Each MapService keeps its map in memory; when the other one committed, the next commit rebuilds
from the store first (PRAGMA data_version), so instance ids never clash and merges see every
observation; a fused request already stored (the agent re-sent it to the other edge after a
failover) is not stored twice."""

from __future__ import annotations

from pathlib import Path

from edge_server.map.service import MapService


def test_two_services_on_one_store_keep_one_map(tmp_path: Path) -> None:
    db = tmp_path / "site.sqlite"
    a, b = MapService(db), MapService(db)
    try:
        views = [(i, (1.0 + 0.01 * i, 2.0, 0.1)) for i in range(4)]
        ia, _ = a.add_views("r1", "r1", "mug", 0, 0.9, views, "q1")
        # b has not seen a's commit in memory: it rebuilds first, so its new id is fresh
        far = [(i, (5.0, 5.0 + 0.01 * i, 0.1)) for i in range(4)]
        ib, _ = b.add_views("r1", "r1", "can", 0, 0.9, far, "q2")
        assert ib.instance_id != ia.instance_id and b.reloads == 1
        # the re-sent request q1 answered again by b: not stored twice, same instance
        again, changed = b.add_views("r1", "r1", "mug", 0, 0.9, views, "q1")
        assert again.instance_id == ia.instance_id and not changed and b.duplicates == 1
        # a later observation of the mug through b merges into a's instance
        near = [(0, (1.05, 2.0, 0.1))]
        merged, _ = b.add_views("r1", "r1", "mug", 0, 0.9, near, "q3")
        assert merged.instance_id == ia.instance_id
        # a sees everything b did once it commits again (and both serve the same map)
        a.add_views("r1", "r1", "can", 0, 0.9, far[:1], "q4")
        labels_a = sorted(i.label for i in a.instances())
        labels_b = sorted(i.label for i in b.instances())
        assert labels_a == ["can", "mug"] and labels_b == ["can", "mug"]
        assert a._store.count_observations() == 4 + 4 + 1 + 1  # q1 once, not twice
    finally:
        a.close()
        b.close()
