"""The TOML configs the demo writes for the edge and agent daemons (plain text, no templates)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from edge_server.demo.score import world_to_odom


def edge_toml(out: Path, lcm_url: str, cloud_url: str, model_dir: Path, t_est_ms: float) -> str:
    return f"""edge_id = "edge-demo"
[link]
lcm_url = "{lcm_url}"
start_hub = false
[http]
host = "127.0.0.1"
port = 0
port_file = "{out / "edge.port"}"
[work]
model_dir = "{model_dir}"
workers = 0
view_timeout_s = 20.0
[map]
db_path = "{out / "edge-map.sqlite"}"
merge_radius_m = 0.5
[log]
file = "{out / "edge.log"}"
max_bytes = 10485760
backups = 3
[cloud.latency]
cold_start_ms = {t_est_ms}
db_path = "{out / "cloud-latency.sqlite"}"
[cloud.service]
kind = "cloudsight"
base_url = "{cloud_url}"
first_poll_ms = 100.0
poll_interval_ms = 100.0
[viz]
rerun_path = "{out / "demo.rrd"}"
"""


#: issue 18's mission variants: the agent's [viewpoints] / [mission] settings. baseline is pinned:
#: the paper's 1.3 m, four views, the greedy nearest-next order; tour: the size-adaptive ranges,
#: a shortest tour on the robot's grid and blocked viewpoints skipped from the grid; tour+active:
#: and the edge's interim answers stop an object's views once they cannot change the decision.
VARIANTS: dict[str, str] = {
    "baseline": """[viewpoints]
range_mode = "fixed"
radius_m = 1.3
[mission]
order = "greedy"
skip_blocked = false
active = false
""",
    "tour": """[viewpoints]
range_mode = "size"
[mission]
order = "tour"
skip_blocked = true
active = false
""",
    "tour+active": """[viewpoints]
range_mode = "size"
[mission]
order = "tour"
skip_blocked = true
active = true
""",
}


def agent_toml(
    lcm_url: str,
    serial: str,
    camera: str,
    time_scale: float,
    start: Sequence[float],
    survey_points: Sequence[Sequence[float]],
    t_tol_ms: int,
    log_file: str = "",
    explore: bool = False,
    explore_budget_s: float = 900.0,
    variant: str = "",
    record_lcm: str = "",
) -> str:
    """The agent's config; `explore` adds frontier exploration (worlds without survey spots),
    `variant` one of `VARIANTS` (empty: the agent's defaults)."""
    poses = ", ".join(
        f"[{x:.3f}, {y:.3f}, 0.0]" for x, y in (world_to_odom(p, start) for p in survey_points)
    )
    return f"""[agent]
robot_id = "robot0"
lcm_url = "{lcm_url}"
repeat = false
log_file = "{log_file}"
log_max_bytes = 10485760
log_backups = 3
record_lcm = "{record_lcm}"
[base]
port = "{serial}"
time_scale = {time_scale}
move_timeout_s = 60.0
settle_s = 0.2
[camera]
kind = "remote"
address = "{camera}"
[survey]
steps = 8
poses = [{poses}]
[link]
t_tol_ms = {t_tol_ms}
result_timeout_s = 60.0
[explore]
enabled = {"true" if explore else "false"}
budget_s = {explore_budget_s}
""" + VARIANTS.get(variant, "")
