"""Fixtures shared across the packages' tests."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from lcmtypes.transport import HubProcess, ensure_hub


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def hub_url() -> Iterator[str]:
    """A tcpq:// URL served by a loopback LCM hub of the test module's own."""
    url = f"tcpq://127.0.0.1:{free_port()}"
    hub = ensure_hub(url)
    assert isinstance(hub, HubProcess)
    yield url
    hub.stop()


# Tests that need nothing beyond the robot's install ('.[agent]') and the test tools (pytest,
# pytest-timeout, hypothesis): no Open3D, onnxruntime, scikit-learn, numba, pybullet_data,
# pyrealsense2. Checked by running them in a fresh '.[agent]' venv. Whole files, or single tests
# ("file::test"). `pytest -m agent_only` collects only these files, so it also runs where the
# other test files cannot even be imported (the robot venv, an arm64 root).
AGENT_ONLY = frozenset(
    {
        "tests/agent/test_config.py",
        "tests/agent/test_frame_expected.py",
        "tests/agent/test_frugal.py",
        "tests/agent/test_link.py",
        "tests/agent/test_messages.py",
        "tests/agent/test_mission.py",
        "tests/agent/test_notify.py",
        "tests/agent/test_perception.py",
        "tests/agent/test_scan.py",
        "tests/agent/test_viewpoints.py",
        "tests/agent/test_end_to_end.py::test_bad_config_exits_2_naming_the_field",
        "tests/agent/test_stop_on_exit.py::test_stop_command_reads_the_port_from_the_config",
        "tests/firmware_bridge/test_camera_remote.py",
        "tests/firmware_bridge/test_camera_replay.py",
        "tests/firmware_bridge/test_camera_uvc.py",
        "tests/firmware_bridge/test_emulator.py",
        "tests/firmware_bridge/test_oi_cli.py",
        "tests/firmware_bridge/test_oi_driver.py",
        "tests/firmware_bridge/test_oi_odometry.py",
        "tests/firmware_bridge/test_oi_parser.py",
        "tests/firmware_bridge/test_oi_protocol.py",
        "tests/firmware_bridge/test_oi_safety.py",
        "tests/lcmtypes/test_bindings.py",
        "tests/lcmtypes/test_bus.py",
        "tests/lcmtypes/test_codec.py",
        "tests/lcmtypes/test_codec_fuzz.py",
        "tests/lcmtypes/test_codec_organized.py",
        "tests/lcmtypes/test_images.py",
        "tests/lcmtypes/test_logging_and_spy.py",
        "tests/lcmtypes/test_messages.py",
        "tests/lcmtypes/test_tcpq.py",
        "tests/lcmtypes/test_udpm_netns.py",
        "tests/test_check_arm_wheels.py",
        "tests/test_make_targets.py",
    }
)
_AGENT_ONLY_FILES = frozenset(n.split("::")[0] for n in AGENT_ONLY)


def _rel(path: Path, config: pytest.Config) -> str:
    return path.resolve().relative_to(config.rootpath.resolve()).as_posix()


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    if config.getoption("markexpr") != "agent_only" or collection_path.suffix != ".py":
        return None
    if not collection_path.name.startswith("test_"):
        return None
    return _rel(collection_path, config) not in _AGENT_ONLY_FILES


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        rel = _rel(item.path, config)
        if rel in AGENT_ONLY or f"{rel}::{item.name.split('[')[0]}" in AGENT_ONLY:
            item.add_marker(pytest.mark.agent_only)
