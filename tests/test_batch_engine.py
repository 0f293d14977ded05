"""The local Dask cluster listens on loopback only, on free ports, and is gone after the job."""

from __future__ import annotations

import socket

import psutil

from igl_face.batch.engine import dask_client


def _listening() -> set[tuple[str, int]]:
    return {(c.laddr.ip, c.laddr.port) for c in psutil.Process().net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN}


def test_local_cluster_binds_loopback_free_ports_and_stops():
    before = _listening()
    held = socket.socket()  # the dashboard's customary port is taken: the cluster must not care
    try:
        held.bind(("127.0.0.1", 8787))
        held.listen()
    except OSError:
        held.close()
        held = None
    try:
        with dask_client(None, 1) as client:
            assert client.scheduler.address.startswith("tcp://127.0.0.1:")
            workers = client.scheduler_info()["workers"]
            assert workers and all(w.startswith("tcp://127.0.0.1:") for w in workers)
            opened = _listening() - before - {("127.0.0.1", 8787)}
            assert opened, "the scheduler listens somewhere"
            assert all(ip == "127.0.0.1" for ip, _ in opened), opened
            assert client.submit(sum, [1, 2, 3]).result() == 6
        assert not (_listening() - before - {("127.0.0.1", 8787)}), "the cluster stopped listening"
    finally:
        if held is not None:
            held.close()
