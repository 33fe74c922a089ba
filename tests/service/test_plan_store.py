import numpy as np

from service.plan_store import PlanStore, StoredPlan


def plan(pid: str, n: int = 10) -> StoredPlan:
    z = np.zeros((n, 6))
    return StoredPlan(pid, {"ok": True, "plan_id": pid}, b"{}", np.zeros(n), z, z, z)


def test_lru_eviction_and_touch():
    s = PlanStore(max_plans=2)
    s.put(plan("a"), "ka")
    s.put(plan("b"))
    assert s.get("a") is not None  # touch a: b is now the oldest
    s.put(plan("c"))
    assert "b" not in s and "a" in s and "c" in s and len(s) == 2
    assert s.lookup_request("ka").plan_id == "a"


def test_byte_bound_keeps_the_newest():
    one = plan("x", 1000).nbytes
    s = PlanStore(max_plans=100, max_bytes=int(2.5 * one))
    for pid in "pqrs":
        s.put(plan(pid, 1000))
    assert len(s) == 2 and "s" in s and "r" in s
    assert s.lookup_request("nothing") is None
