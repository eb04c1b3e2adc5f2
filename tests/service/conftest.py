"""Fixtures: a coordinator in a subprocess (``server``) or in a thread (``app_server``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from svc_helpers import ServerProcess, kill_recorded_workers


@pytest.fixture
def server(tmp_path):
    started: list[ServerProcess] = []

    def make(workers: int = 2, data_dir: Path | None = None, env: dict | None = None,
             args: tuple[str, ...] = (), prefix: tuple[str, ...] = ()):
        s = ServerProcess(data_dir or tmp_path / "data", workers, env, args, prefix).start()
        started.append(s)
        return s

    yield make
    for s in started:
        s.stop()


@pytest.fixture
def app_server(tmp_path):
    """``make(workers=0, token=None, dispatch=True, name=None, executor=None, teardown=None,
    **config)``: a coordinator in this process (a thread), without workers unless asked, on
    ``tmp_path/name`` (a second call on one name is a restart, or a second coordinator on
    that folder). At the end each app still open is closed, then ``teardown(app)`` runs (say,
    ``executor.close(disconnect=False)`` for a Ray executor the test made) and the workers
    its folder recorded are killed."""
    from service.app import App, Config

    apps = []

    def make(workers: int = 0, token: str | None = None, dispatch: bool = True,
             name: str | None = None, executor=None, teardown=None, **kw):
        app = App(Config(port=0, data_dir=tmp_path / (name or f"app{len(apps)}"),
                         workers=workers, token=token, **kw), executor=executor)
        apps.append((app, teardown))
        host, port = app.start(dispatch=dispatch)
        app.base = f"http://{host}:{port}"
        return app

    yield make
    for app, teardown in apps:
        app.close()
        if teardown is not None:
            teardown(app)
        kill_recorded_workers(app.data_dir)


@pytest.fixture(scope="session")
def ray_cluster():
    """A Ray cluster private to this test session (``ray.cluster_utils.Cluster``): a head
    without CPUs (the coordinator's supervisor lives there) and two 1-CPU worker nodes. Its
    files stay under a private RAY_TMPDIR; it is shut down by the processes' own ids (never
    ``ray stop``)."""
    ray = pytest.importorskip("ray")
    import os
    import shutil
    import tempfile

    from ray.cluster_utils import Cluster

    tmp = tempfile.mkdtemp(prefix="c3r", dir="/tmp")  # short: Ray's socket paths are limited
    old = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = tmp
    os.makedirs(f"{tmp}/ray")
    small = {"object_store_memory": 78 << 20, "include_dashboard": False}
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 0, "temp_dir": f"{tmp}/ray", **small})
    cluster.workers_args = {"num_cpus": 1, "object_store_memory": 78 << 20}
    for _ in range(2):
        cluster.add_node(**cluster.workers_args)
    cluster.wait_for_nodes()
    yield cluster
    if ray.is_initialized():
        ray.shutdown()
    cluster.shutdown()
    if old is None:
        os.environ.pop("RAY_TMPDIR", None)
    else:
        os.environ["RAY_TMPDIR"] = old
    shutil.rmtree(tmp, ignore_errors=True)
