"""Training views as Ray tasks (`robocloud train --ray ADDRESS`, the optional `scale` extra).

One task per mesh, the same `dataset.run_job` the local process pool runs, each task one CPU;
the results come back in any order and `dataset.build` sorts them, so the data set is the same
as the local pool's for the same plan (each mesh is seeded by its job). The cluster's nodes
need the `robocloud[sim]` install (the renderer, the robot's segmentation, ESF); nothing else is
shipped: a job names its mesh (catalog class + instance), each node builds it itself.
"""

from __future__ import annotations

import logging
import os
from typing import TYPE_CHECKING, Any

from edge_server.errors import EdgeError

if TYPE_CHECKING:
    from edge_server.training.dataset import Job

log = logging.getLogger(__name__)


def _job(job: Job) -> dict[str, Any]:
    """A Ray task: one mesh (one thread for OpenMP, like the local pool's initializer)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    from edge_server.training.dataset import run_job

    return run_job(job)


def run_on_ray(jobs: list[Job], address: str) -> tuple[list[dict[str, Any]], int]:
    """Run `jobs` on the cluster at `address`; returns (results, CPUs of the cluster)."""
    from tqdm import tqdm

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # Ray reports usage outside otherwise
    try:
        import ray
    except ImportError as exc:
        raise EdgeError("train --ray needs Ray: pip install 'robocloud[scale]'") from exc
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, namespace="robocloud", logging_level=logging.WARNING,
                 log_to_driver=False)  # fmt: skip
    try:
        cpus = int(ray.cluster_resources().get("CPU", 0))  # type: ignore[no-untyped-call]
        log.info("ray: %d meshes on %s (%d CPUs)", len(jobs), address, cpus)
        task = ray.remote(num_cpus=1, max_retries=1)(_job)  # a lost node's mesh runs again
        pending = [task.remote(j) for j in jobs]
        results: list[dict[str, Any]] = []
        with tqdm(total=len(jobs), desc="meshes (ray)", unit="mesh") as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                results.extend(ray.get(done))
                bar.update(len(done))
        return results, cpus
    finally:
        if started:
            ray.shutdown()
