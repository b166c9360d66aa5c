"""The Ray backend (`work.backend = "ray"`) and `robocloud train --ray` on a local two-node cluster.

The test starts the cluster itself (tests/edge_server/ray_support.py): two nodes on this machine
inside a private network namespace with nothing but loopback, both `--node-ip-address=127.0.0.1
--num-cpus=1`, a 100 MB object store, no dashboard, usage stats off, its temp dir under the
test's tmp path; stopped after. The cases (tests/edge_server/ray_cases.py) run inside the
namespace with pytest. Needs root and iproute2 (CI runs as root: there it must run).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.deps import require
from tests.edge_server.ray_support import REPO, Cluster, env, is_loopback, listeners, local_cluster
from tests.edge_server.ray_support import why_not as cannot


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    require("ray")  # declared in '.[dev]' (via '.[scale]'): missing is a broken install
    why = cannot()
    if why is not None:
        if os.environ.get("CI"):
            pytest.fail(f"the Ray cluster test cannot run in CI: {why}")
        pytest.skip(why)
    # a short path: Ray's Unix socket paths live under it (108-byte limit)
    with tempfile.TemporaryDirectory(prefix="rc-ray-") as tmp, local_cluster(Path(tmp)) as c:
        yield c


def test_the_cluster_has_two_nodes_and_listens_only_on_loopback(cluster: Cluster) -> None:
    links = subprocess.run(
        ["ip", "-n", cluster.ns, "-o", "link"], check=True, capture_output=True, text=True
    ).stdout
    assert [line.split(":")[1].strip() for line in links.splitlines()] == ["lo"]
    rows = listeners(cluster.ns)
    assert sum("raylet" in p for _, p in rows) >= 2 and any("gcs_server" in p for _, p in rows)
    assert [a for a, _ in rows if not is_loopback(a)] == [], rows


@pytest.mark.timeout(1200)
def test_ray_cases_inside_the_cluster_namespace(cluster: Cluster) -> None:
    e = env()
    e["RC_RAY_ADDRESS"] = cluster.address
    res = subprocess.run(
        [*cluster.prefix(), sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         "-o", "timeout=600", "--durations=10", "tests/edge_server/ray_cases.py"],
        cwd=REPO, env=e, capture_output=True, text=True, timeout=1150,
    )  # fmt: skip
    print(res.stdout[-6000:], res.stderr[-3000:])
    assert res.returncode == 0, res.stdout[-6000:]
    assert " passed" in res.stdout and "skipped" not in res.stdout.splitlines()[-1]
