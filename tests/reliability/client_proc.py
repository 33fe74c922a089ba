"""A UI client as its own process (the client-loss test SIGKILLs it mid-execution).

    python -m tests.reliability.client_proc PORT J1 .. J6
prints one JSON line {"execution_id", "plan_id", "client_id"} once streaming started, then idles.
"""

import json
import sys
import time

from clients.client import Client


def main() -> None:
    port = int(sys.argv[1])
    goal = [float(v) for v in sys.argv[2:8]]
    c = Client(connect=f"tcp/127.0.0.1:{port}", timeout_s=30)
    start = c.status()["arm"]["q"]
    plan = c.plan({"joints": goal, "start": start})
    ex = c.execute(plan["plan_id"])
    print(json.dumps({"execution_id": ex.execution_id, "plan_id": plan["plan_id"], "client_id": c.client_id}), flush=True)
    while True:
        time.sleep(1)


if __name__ == "__main__":
    main()
