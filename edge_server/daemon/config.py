"""Typed configuration of the edge daemon: TOML -> frozen dataclasses, validated at start.

    [link]   lcm_url, start_hub
    [http]   host, port, token_env, token_file, port_file
    [work]   model_dir, workers, queue_size, robot_queue_size, max_open_requests,
             robot_open_requests, view_timeout_s, heartbeat_s,
             max_pool_rebuilds, pool_rebuild_backoff_s, max_view_bytes, max_t_tol_ms,
             backend, ray_address
    [map]    db_path, merge_radius_m, shared_frame, use_external_pose
    [learn]  enabled, db_path, guards, lookup, retrain (the knowledge loop)
    [log]    file, max_bytes, backups (lcmtypes/logs.py)
    [cloud]  the cloud phase transition (edge_server/cloud/config.py)

Every bad value raises ConfigError naming the field; `robocloud-edge` exits 2 on it.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from edge_server.cloud.config import CloudConfig
from edge_server.cloud.config import from_mapping as cloud_from_mapping
from edge_server.errors import CloudConfigError, ConfigError, EdgeError

if TYPE_CHECKING:
    from edge_server.knowledge.learner import KnowledgeConfig
    from edge_server.knowledge.retrain import RetrainConfig


def _check(ok: bool, name: str, why: str) -> None:
    if not ok:
        raise ConfigError(f"{name}: {why}")


@dataclass(frozen=True)
class LinkConfig:
    """lcm_url: the LCM URL (tcpq://127.0.0.1:7700 on one machine); start_hub: start the
    loopback TCP hub when the URL is tcpq:// on this machine and none listens."""

    lcm_url: str = "tcpq://127.0.0.1:7700"
    start_hub: bool = True


@dataclass(frozen=True)
class HttpConfig:
    """host/port of the HTTP API (port 0 = any free port; port_file receives the bound one);
    the bearer token for state-changing endpoints comes from env `token_env` or `token_file`."""

    host: str = "127.0.0.1"
    port: int = 8080
    token_env: str = "ROBOCLOUD_TOKEN"
    token_file: str = ""
    port_file: str = ""

    def __post_init__(self) -> None:
        _check(0 <= self.port <= 65535, "http.port", "must be 0..65535")

    def token(self) -> str | None:
        value = os.environ.get(self.token_env, "")
        if not value and self.token_file:
            value = Path(self.token_file).read_text().strip()
        return value or None


@dataclass(frozen=True)
class WorkConfig:
    """model_dir: the 3D recogniser (model_card.json + ONNX); detector_dir: the 2D detector for
    RC_IMAGE frames ("" = the 2D path is off); psi_thr_2d: its Ψthr (softmax; the paper: 0.7);
    min_view_agreement: an object is doubtful when fewer than this share of its views name the
    fused label (0 = off; only with psi = "votes"); psi: the 3D path's local confidence,
    "openset" (shape-ratio and voter p-values fused over the views, docs/recognition.md; the
    default) or
    "votes" (the paper's Ψ = votes/(K-1), most confident view, plus the agreement rule); the
    gate's Ψthr is the model card's for that method unless [cloud.gate] psi_thr is set;
    workers: recognition processes (0 = one per core); worker_nice: how
    much lower the workers' CPU priority is than the daemon's (0-19; the loop that answers
    deadlines must not queue behind them); queue_size: views waiting for a worker before new
    ones are answered `busy`; robot_queue_size: views of one robot waiting at most (its quota:
    beyond it that robot's views are `busy`; robots are served in turn, docs/scale.md);
    max_open_requests: objects in progress at once; robot_open_requests: objects of one robot
    in progress at once (a robot opening more gets `busy`); view_timeout_s:
    how long after an object's last view the edge stops waiting for the rest; heartbeat_s:
    RC_STATUS period. max_pool_rebuilds: consecutive rebuilds of a worker pool whose worker died
    before recognition is declared down (/healthz "failed", no watchdog); pool_rebuild_backoff_s:
    the first rebuild's delay, doubled per consecutive failure. max_view_bytes: cloud + crop bytes
    of one view, larger views are refused on arrival (BAD_PAYLOAD, "too large"); max_t_tol_ms: the
    most a request may let the edge wait for the public cloud (larger asks get this, counted).
    backend: where recognition runs, "process" (a local process pool, the default) or "ray"
    (`workers` actors on the Ray cluster at `ray_address`, e.g. "127.0.0.1:6379" when the edge
    is a node of the cluster (tested), or "ray://HEAD:10001" (Ray Client, not tested here); needs
    the `scale` extra; docs/scale.md);
    with "ray", `workers` must be set (>= 1: one actor per worker, one CPU each)."""

    model_dir: str = "models/recognition"
    detector_dir: str = ""
    psi_thr_2d: float = 0.7
    min_view_agreement: float = 0.5
    psi: str = "openset"
    workers: int = 0
    worker_nice: int = 10
    queue_size: int = 64
    robot_queue_size: int = 16
    max_open_requests: int = 2048  # a fleet keeps ~1 object open per robot (docs/scale.md)
    robot_open_requests: int = 32
    view_timeout_s: float = 5.0
    heartbeat_s: float = 1.0
    max_pool_rebuilds: int = 5
    pool_rebuild_backoff_s: float = 0.5
    max_view_bytes: int = 4 * 1024 * 1024
    max_t_tol_ms: int = 10_000
    backend: str = "process"
    ray_address: str = ""

    def __post_init__(self) -> None:
        _check(self.workers >= 0, "work.workers", "must be >= 0")
        _check(self.backend in ("process", "ray"), "work.backend", "must be 'process' or 'ray'")
        if self.backend == "ray":
            _check(bool(self.ray_address), "work.ray_address", "must be set with backend 'ray'")
            _check(self.workers >= 1, "work.workers", "must be >= 1 with backend 'ray' (actors)")
        _check(self.max_pool_rebuilds >= 0, "work.max_pool_rebuilds", "must be >= 0")
        _check(
            0 <= self.pool_rebuild_backoff_s <= 60, "work.pool_rebuild_backoff_s", "must be 0..60 s"
        )
        _check(self.max_view_bytes >= 1024, "work.max_view_bytes", "must be >= 1024")
        _check(self.max_t_tol_ms >= 0, "work.max_t_tol_ms", "must be >= 0")
        _check(0 <= self.worker_nice <= 19, "work.worker_nice", "must be in [0, 19]")
        _check(0.0 <= self.psi_thr_2d <= 1.0, "work.psi_thr_2d", "must be in [0, 1]")
        _check(
            0.0 <= self.min_view_agreement <= 1.0, "work.min_view_agreement", "must be in [0, 1]"
        )
        _check(self.psi in ("openset", "votes"), "work.psi", "must be 'openset' or 'votes'")
        _check(self.queue_size >= 1, "work.queue_size", "must be >= 1")
        _check(self.max_open_requests >= 1, "work.max_open_requests", "must be >= 1")
        _check(self.robot_queue_size >= 1, "work.robot_queue_size", "must be >= 1")
        _check(self.robot_open_requests >= 1, "work.robot_open_requests", "must be >= 1")
        _check(
            self.view_timeout_s > 0 and math.isfinite(self.view_timeout_s),
            "work.view_timeout_s",
            "must be > 0",
        )
        _check(self.heartbeat_s > 0, "work.heartbeat_s", "must be > 0")

    def n_workers(self) -> int:
        return self.workers or (os.cpu_count() or 1)


@dataclass(frozen=True)
class MapConfig:
    """db_path: SQLite file of the semantic map; merge_radius_m: observations closer than this
    join an instance; shared_frame: one map frame for all robots ("" = one per robot);
    use_external_pose: place objects with the latest RC_POSE of a non-"odom" frame."""

    db_path: str = "edge-map.sqlite"
    merge_radius_m: float = 0.5
    shared_frame: str = ""
    use_external_pose: bool = False

    def __post_init__(self) -> None:
        _check(0 < self.merge_radius_m <= 10, "map.merge_radius_m", "must be in (0, 10] m")


@dataclass(frozen=True)
class LearnConfig:
    """The knowledge loop (docs/knowledge.md): enabled keeps what the public cloud teaches;
    db_path: its SQLite store ("" = the map's database file, so both survive together).
    Guards (knowledge.guards.GuardConfig): min_score — a scored answer's service score in
    [0, 1]; min_agree — weight of agreeing answers a label needs (≥ 1); min_services —
    distinct services. Lookup (knowledge.learner.KnowledgeConfig): min_view_share — share of
    an object's views in (0, 1] that must vote the learned label; min_psi — a view votes with
    S above this, in [0, 1); audit_every — every n-th learned answer is re-asked in the
    background (0 = never). Retraining (knowledge.retrain): retrain — fit the SVM voter with
    the learned labels in the background and swap it in when it is not worse on the known
    classes' held-out views; models_dir — where retrained models live ("" = next to the store,
    `<db>.models`); retrain_every_s — schedule; retrain_min_new — size trigger (accepted
    exemplars since the last fit); retrain_tolerance — allowed drop of held-out accuracy;
    base_train / held_out — the training data set's train.npz / eval.npz ("" = the base
    model's matcher views / its voter_check.npz). Ageing: max_exemplars — live exemplars kept
    (the oldest beyond it are evicted); max_age_s — exemplars older than this are evicted (0 =
    never), checked every maintain_every_s. Retention of the stored view clouds (crops are never
    stored): points_max_age_s, points_max_views (knowledge.learner.KnowledgeConfig).
    Out-of-range values are refused at start-up (ConfigError)."""

    enabled: bool = True
    db_path: str = ""
    min_score: float = 0.6
    min_agree: float = 2.0
    min_services: int = 1
    min_view_share: float = 0.75
    min_psi: float = 0.0
    audit_every: int = 0
    retrain: bool = True
    models_dir: str = ""
    retrain_every_s: float = 3600.0
    retrain_min_new: int = 3
    retrain_tolerance: float = 0.0
    base_train: str = ""
    held_out: str = ""
    max_exemplars: int = 10_000
    max_age_s: float = 0.0
    maintain_every_s: float = 600.0
    points_max_age_s: float = 30 * 86400.0
    points_max_views: int = 40_000

    def __post_init__(self) -> None:
        _check(self.maintain_every_s > 0, "learn.maintain_every_s", "must be > 0")
        self.knowledge()  # validates (GuardConfig / KnowledgeConfig raise ConfigError/…)
        self.retrain_config()

    def retrain_config(self) -> RetrainConfig:
        """The `RetrainConfig` these settings describe."""
        from edge_server.knowledge.retrain import RetrainConfig

        try:
            rc: RetrainConfig = RetrainConfig(
                every_s=self.retrain_every_s,
                min_new_exemplars=self.retrain_min_new,
                check_every_s=min(10.0, self.retrain_every_s),
                tolerance=self.retrain_tolerance,
            )
        except EdgeError as exc:
            raise ConfigError(f"learn: {exc}") from exc
        return rc

    def models_root(self, store_path: str) -> Path:
        """Directory of the retrained models for a store at `store_path`."""
        return Path(self.models_dir) if self.models_dir else Path(f"{store_path}.models")

    def knowledge(self) -> KnowledgeConfig:
        """The `KnowledgeConfig` these settings describe."""
        from edge_server.knowledge.guards import GuardConfig
        from edge_server.knowledge.learner import KnowledgeConfig

        try:
            guards = GuardConfig(
                min_score=self.min_score, min_agree=self.min_agree, min_services=self.min_services
            )
            cfg: KnowledgeConfig = KnowledgeConfig(
                guards=guards,
                min_view_share=self.min_view_share,
                min_psi=self.min_psi,
                audit_every=self.audit_every,
                max_exemplars=self.max_exemplars,
                max_age_s=self.max_age_s,
                points_max_age_s=self.points_max_age_s,
                points_max_views=self.points_max_views,
            )
        except EdgeError as exc:
            raise ConfigError(f"learn: {exc}") from exc
        return cfg


@dataclass(frozen=True)
class LogConfig:
    """file: also log to this file ("" = stderr only); max_bytes: rotate it at this size, keeping
    `backups` old files (0 = never rotate here: reopen when logrotate moves it)."""

    file: str = ""
    max_bytes: int = 10 * 1024 * 1024
    backups: int = 5

    def __post_init__(self) -> None:
        _check(self.max_bytes >= 0, "log.max_bytes", "must be >= 0 (0: for logrotate)")
        _check(self.backups >= 1, "log.backups", "must be >= 1")


@dataclass(frozen=True)
class VizConfig:
    """Visual debugging (docs/viz.md): rerun_path — write a Rerun recording of the edge's views,
    answers, path, map objects and grid to this .rrd file ("" = off, the default; needs the
    optional `viz` extra); max_points — points shown per view; grid_every_s — how often the
    occupancy grid is re-logged while scans arrive."""

    rerun_path: str = ""
    max_points: int = 4096
    grid_every_s: float = 2.0

    def __post_init__(self) -> None:
        _check(self.max_points >= 1, "viz.max_points", "must be >= 1")
        _check(self.grid_every_s >= 0, "viz.grid_every_s", "must be >= 0")


@dataclass(frozen=True)
class EdgeConfig:
    edge_id: str = "edge"
    link: LinkConfig = field(default_factory=LinkConfig)
    http: HttpConfig = field(default_factory=HttpConfig)
    work: WorkConfig = field(default_factory=WorkConfig)
    map: MapConfig = field(default_factory=MapConfig)
    learn: LearnConfig = field(default_factory=LearnConfig)
    log: LogConfig = field(default_factory=LogConfig)
    cloud: CloudConfig = field(default_factory=CloudConfig)
    viz: VizConfig = field(default_factory=VizConfig)


T = TypeVar("T")


def _build(cls: type[T], data: Any, where: str) -> T:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}")
    for key, value in data.items():
        default = getattr(cls(), key)
        if isinstance(default, bool) or isinstance(value, bool):
            ok = isinstance(value, bool) and isinstance(default, bool)
        elif isinstance(default, float):
            ok = isinstance(value, int | float)
        else:
            ok = isinstance(value, type(default))
        if not ok:
            raise ConfigError(
                f"{where}.{key}: expected {type(default).__name__}, got {type(value).__name__}"
            )
    defaults = cls()
    values = {
        k: float(v) if isinstance(getattr(defaults, k), float) else v for k, v in data.items()
    }
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def from_mapping(data: Mapping[str, Any]) -> EdgeConfig:
    known = {"edge_id", "link", "http", "work", "map", "learn", "log", "cloud", "viz"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"unknown top-level key(s) {unknown}")
    try:
        cloud = cloud_from_mapping(data.get("cloud", {}))
    except CloudConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith("cloud") else f"cloud.{msg}") from exc
    edge_id = data.get("edge_id", "edge")
    _check(isinstance(edge_id, str) and bool(edge_id), "edge_id", "must be a non-empty string")
    return EdgeConfig(
        edge_id=edge_id,
        link=_build(LinkConfig, data.get("link", {}), "link"),
        http=_build(HttpConfig, data.get("http", {}), "http"),
        work=_build(WorkConfig, data.get("work", {}), "work"),
        map=_build(MapConfig, data.get("map", {}), "map"),
        learn=_build(LearnConfig, data.get("learn", {}), "learn"),
        log=_build(LogConfig, data.get("log", {}), "log"),
        cloud=cloud,
        viz=_build(VizConfig, data.get("viz", {}), "viz"),
    )


def load(path: str | Path) -> EdgeConfig:
    """Read and validate a TOML config file."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config {path} is not valid TOML: {exc}") from exc
    return from_mapping(data)
