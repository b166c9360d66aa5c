"""The edge daemon's typed config: the example loads; bad values name their field; exit 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from edge_server.daemon.config import from_mapping, load
from edge_server.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]


def test_example_config_loads() -> None:
    cfg = load(ROOT / "deploy" / "edge.toml")
    assert cfg.link.start_hub is True and cfg.work.view_timeout_s == 5.0
    assert cfg.cloud.gate.psi_thr is None and cfg.work.psi == "openset"  # Ψthr from the card


def test_learn_settings_reach_the_knowledge_config() -> None:
    cfg = from_mapping({"learn": {"min_agree": 3, "min_view_share": 0.6, "audit_every": 5}})
    kc = cfg.learn.knowledge()
    assert kc.guards.min_agree == 3.0 and kc.min_view_share == 0.6 and kc.audit_every == 5
    example = load(ROOT / "deploy" / "edge.toml").learn.knowledge()
    assert example.min_view_share == 0.75 and example.guards.min_agree == 2.0


def test_recognition_workers_run_at_lower_priority() -> None:
    """work.worker_nice: the pool's initializer lowers each worker's CPU priority."""
    import multiprocessing
    import os
    from concurrent.futures import ProcessPoolExecutor

    from edge_server.daemon import worker

    mine = os.getpriority(os.PRIO_PROCESS, 0)
    with ProcessPoolExecutor(
        1,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=worker.init,
        initargs=(str(ROOT / "models" / "recognition"), "", 7),
    ) as pool:
        theirs = pool.submit(os.getpriority, os.PRIO_PROCESS, 0).result(timeout=120)
    assert theirs == min(19, mine + 7)


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"work": {"queue_size": 0}}, "work.queue_size"),
        ({"work": {"view_timeout_s": "5"}}, "work.view_timeout_s"),
        ({"link": {"start_hub": 1}}, "link.start_hub"),
        ({"http": {"port": 70000}}, "http.port"),
        ({"map": {"merge_radius_m": -1}}, "map.merge_radius_m"),
        ({"map": {"bogus": 1}}, "map"),
        ({"cloud": {"gate": {"psi_thr": 2}}}, "cloud.gate.psi_thr"),
        ({"work": {"worker_nice": 20}}, "work.worker_nice"),
        ({"learn": {"min_view_share": 0.0}}, "learn"),
        ({"learn": {"min_agree": 0.5}}, "learn"),
        ({"learn": {"min_score": 1.5}}, "learn"),
        ({"nonsense": {}}, "top-level"),
    ],
)
def test_bad_values_name_the_field(data: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        from_mapping(data)


def test_daemon_exits_2_on_a_bad_config(tmp_path: Path) -> None:
    bad = tmp_path / "edge.toml"
    bad.write_text("[work]\nqueue_size = -3\n")
    proc = subprocess.run(
        [sys.executable, "-m", "edge_server.daemon", "--config", str(bad)],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert proc.returncode == 2
    assert "work.queue_size" in proc.stderr


def test_the_ray_backend_is_typed_config_and_the_process_pool_stays_the_default() -> None:
    assert from_mapping({}).work.backend == "process"
    w = from_mapping({"work": {"backend": "ray", "ray_address": "10.0.0.2:6379", "workers": 4}})
    assert (w.work.backend, w.work.ray_address, w.work.n_workers()) == ("ray", "10.0.0.2:6379", 4)
    for bad, field in (
        ({"backend": "dask"}, "work.backend"),
        ({"backend": "ray", "workers": 2}, "work.ray_address"),
        ({"backend": "ray", "ray_address": "h:1"}, "work.workers"),  # 0 = "per core": whose?
    ):
        with pytest.raises(ConfigError, match=field):
            from_mapping({"work": bad})
