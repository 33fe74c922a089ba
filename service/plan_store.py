"""Bounded LRU store of planned trajectories, by ``plan_id``.

The trajectory file is kept as the JSON bytes the worker produced, so serving ``plans/<id>`` never
re-serializes in the server process (whose query handlers must stay quick under load); the
streamer process receives only the numpy arrays, at ``execute``.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True)
class StoredPlan:
    plan_id: str
    summary: dict[str, Any]  # the plan reply (docs/API.md)
    trajectory_json: bytes  # the trajectory file, as sent on adl/<arm>/plans/<plan_id>
    t: np.ndarray = field(repr=False)  # (N,)
    q: np.ndarray = field(repr=False)  # (N, 6)
    qd: np.ndarray = field(repr=False)
    qdd: np.ndarray = field(repr=False)
    dt: float = 0.004
    meta: dict[str, Any] = field(default_factory=dict)  # scene, payload_kg, goal kind (for the arm's monitor)

    @property
    def nbytes(self) -> int:
        return len(self.trajectory_json) + sum(a.nbytes for a in (self.t, self.q, self.qd, self.qdd))


class PlanStore:
    """Thread-safe; evicts least recently used plans beyond ``max_plans`` or ``max_bytes``."""

    def __init__(self, max_plans: int = 64, max_bytes: int = 512 << 20):
        self.max_plans = max_plans
        self.max_bytes = max_bytes
        self._plans: OrderedDict[str, StoredPlan] = OrderedDict()
        self._by_request: dict[str, str] = {}  # canonical request -> plan_id (repeated plans)
        self._bytes = 0
        self._lock = threading.Lock()

    def put(self, plan: StoredPlan, request_key: str | None = None) -> None:
        with self._lock:
            old = self._plans.pop(plan.plan_id, None)
            if old is not None:
                self._bytes -= old.nbytes
            self._plans[plan.plan_id] = plan
            self._bytes += plan.nbytes
            if request_key is not None:
                self._by_request[request_key] = plan.plan_id
            while len(self._plans) > 1 and (len(self._plans) > self.max_plans or self._bytes > self.max_bytes):
                _, gone = self._plans.popitem(last=False)
                self._bytes -= gone.nbytes
            if len(self._by_request) > 4 * self.max_plans:  # drop mappings to evicted plans
                self._by_request = {k: v for k, v in self._by_request.items() if v in self._plans}

    def get(self, plan_id: str) -> StoredPlan | None:
        with self._lock:
            plan = self._plans.get(plan_id)
            if plan is not None:
                self._plans.move_to_end(plan_id)
            return plan

    def lookup_request(self, request_key: str) -> StoredPlan | None:
        with self._lock:
            pid = self._by_request.get(request_key)
        return self.get(pid) if pid is not None else None

    def __len__(self) -> int:
        with self._lock:
            return len(self._plans)

    def __contains__(self, plan_id: str) -> bool:
        with self._lock:
            return plan_id in self._plans
