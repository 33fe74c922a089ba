"""Client errors without a service: absent endpoint, nobody serving, a service that never answers."""

import time

import pytest
import zenoh

from clients.client import Client, ServiceTimeout, ServiceUnavailable
from harness.procs import free_port
from service.config import service_config


def test_unreachable_endpoint_is_service_unavailable():
    with pytest.raises(ServiceUnavailable) as e:
        Client(connect=f"tcp/127.0.0.1:{free_port()}")
    assert "adl-motion serve" in e.value.message


def test_nobody_serving_and_timeouts():
    port = free_port()
    peer = zenoh.open(service_config(listen=f"tcp/127.0.0.1:{port}"))
    held = []
    q = peer.declare_queryable("adl/xarm6/plan", held.append)  # never answers
    try:
        with Client(connect=f"tcp/127.0.0.1:{port}") as c:
            time.sleep(0.2)
            with pytest.raises(ServiceUnavailable):
                c.status(timeout=1)
            assert not c.service_alive(timeout=0.5)
            with pytest.raises(ServiceTimeout):
                c.plan({"joints": [0] * 6}, timeout=0.5)
            with pytest.raises(ServiceTimeout):
                c.wait("nope", timeout=0.1)
    finally:
        for h in held:
            h.drop()
        q.undeclare()
        peer.close()
