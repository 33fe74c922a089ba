"""Client errors without a service: absent endpoint, nobody serving, a service that never answers, a
reply lost on the way."""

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


def test_an_idempotent_query_whose_reply_is_lost_is_asked_once_more():
    """A live service (its liveliness token) whose first answer is lost (the query ends without a reply,
    as when zenoh delivers the final message first): plan, fetch, feasibility and status are asked again
    and get the second answer; execute and stop are not asked again (they are not idempotent); with no
    service token, nothing is asked again."""
    from service.config import Keys

    port = free_port()
    peer = zenoh.open(service_config(listen=f"tcp/127.0.0.1:{port}"))
    keys = Keys("xarm6")
    seen: dict[str, int] = {}

    def lose_the_first(query):
        key = str(query.key_expr)
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > 1:  # the first query of each key ends with no reply (dropped unanswered)
            query.reply(key, '{"ok": true, "answer": %d}' % seen[key])
        query.drop()

    served = [keys.plan, keys.plan_key("p1"), keys.feasibility, keys.service_status, keys.execute, keys.stop]
    qs = [peer.declare_queryable(k, lose_the_first) for k in served]
    try:
        with Client(connect=f"tcp/127.0.0.1:{port}") as c:
            time.sleep(0.2)
            with pytest.raises(ServiceUnavailable):  # no service token: a key nobody serves, not a lost reply
                c.status(timeout=2)
            assert seen[keys.service_status] == 1 and c.replies_lost == 0
            token = peer.liveliness().declare_token(keys.alive_service)
            time.sleep(0.2)
            assert c.status(timeout=2)["answer"] == 2  # its first query (lost) was the token-less one above
            assert c.plan({"joints": [0] * 6}, timeout=2)["answer"] == 2
            assert c.fetch("p1", timeout=2)["answer"] == 2
            assert c.feasibility([{"joints": [0] * 6}], timeout=2)["answer"] == 2
            assert c.replies_lost == 3 and seen[keys.service_status] == 2
            with pytest.raises(ServiceUnavailable):
                c.execute("p1", timeout=2)
            with pytest.raises(ServiceUnavailable):
                c.stop(timeout=2)
            assert seen[keys.execute] == 1 and seen[keys.stop] == 1 and c.replies_lost == 3
            token.undeclare()
    finally:
        for q in qs:
            q.undeclare()
        peer.close()
