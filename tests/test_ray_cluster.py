"""The Ray backend on Ray's own local multi-node test cluster (two nodes of one CPU each).

The benchmark connects by address (as it would to a real head node), its runs spread over both
nodes, and every record and trace lands in the driver's output folder.
"""

from __future__ import annotations

import functools
import sys

import pytest

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

from benchmarks.suite.backends import RayBackend  # noqa: E402
from benchmarks.suite.runner import Task, execute, run_tasks  # noqa: E402
from benchmarks.suite.spec import RunSpec  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    """A head and a worker node, one CPU each; torn down after (no process left behind)."""
    if ray.is_initialized():
        ray.shutdown()
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c
    c.shutdown()
    ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def _on_node(task: Task, out: str | None) -> dict:
    """A benchmark run that also notes the node it ran on."""
    result = execute(task, out)
    result["record"]["node"] = ray.get_runtime_context().get_node_id()
    return result


def test_runs_spread_over_two_nodes_and_come_back(cluster, tmp_path):
    items = [Task("run", run=RunSpec("pure_pursuit", "circle", laps=1, seed=s)) for s in (0, 1)]
    results = run_tasks(items, jobs=1, out_dir=tmp_path, progress=False, fn=_on_node,
                        backend=RayBackend(address=cluster.address))
    records = [r["record"] for r in results]
    assert [r["error"] for r in records] == [None, None]
    assert len({r["node"] for r in records}) == 2  # one CPU per node: the second run had to go to the other
    for r in records:
        assert (tmp_path / r["trace_file"]).is_file()
    assert not ray.is_initialized()  # the backend connected by address, and disconnected after
