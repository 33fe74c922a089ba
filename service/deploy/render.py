"""Render the json5 deployment templates of service/deploy with real paths and endpoints.

    python -m service.deploy.render --certs /etc/adl-motion/certs --out /etc/adl-motion \
        --listen tls/127.0.0.1:7447 --connect tls/localhost:7447

writes service.json5, arm.json5, ui.json5 (and ``--role NAME`` client configs that use NAME.pem).
Each arm controller is an ACL subject of its own: ``--arm-id ID=CN`` (default ``arm0=adl-arm``)
lets the certificate with common name CN publish only ``adl/<arm>/state/ID``, hold only the token
``adl/<arm>/alive/arm/ID`` and serve only ``adl/<arm>/clear_fault/ID`` (docs/SECURITY.md); ``arm.json5``
uses the first arm's certificate.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from service.config import ARM_ID_RE

HERE = Path(__file__).resolve().parent
DEFAULT_ARMS = {"arm0": "adl-arm"}  # arm id -> the common name of its certificate


def arm_acl(arms: dict[str, str]) -> dict[str, str]:
    """The json5 rules, subjects and policies of the arm controllers, one subject per arm certificate."""
    rules, subjects, policies = [], [], []
    for arm_id, cn in arms.items():
        if not re.fullmatch(ARM_ID_RE, arm_id):
            raise ValueError(f"arm id {arm_id!r} must match {ARM_ID_RE}")
        r = f"arm_{arm_id}"
        rules += [
            f'{{ id: "{r}_state", permission: "allow", flows: ["ingress"], messages: ["put"], '
            f'key_exprs: ["adl/@ARM@/state/{arm_id}", "adl/@ARM@/arm/events"] }},',
            f'{{ id: "{r}_interest", permission: "allow", flows: ["egress"], messages: ["declare_subscriber"], '
            f'key_exprs: ["adl/@ARM@/state/**", "adl/@ARM@/arm/events"] }},',
            f'{{ id: "{r}_subscribes", permission: "allow", flows: ["ingress"], messages: ["declare_subscriber"], '
            f'key_exprs: ["adl/@ARM@/setpoints", "adl/@ARM@/status"] }},',
            f'{{ id: "{r}_receives", permission: "allow", flows: ["egress"], messages: ["put"], '
            f'key_exprs: ["adl/@ARM@/setpoints", "adl/@ARM@/status"] }},',
            f'{{ id: "{r}_token", permission: "allow", flows: ["ingress"], messages: ["liveliness_token"], '
            f'key_exprs: ["adl/@ARM@/alive/arm/{arm_id}"] }},',
            # its own clear-fault request only (docs/PROTOCOL.md): it serves it, the UI asks
            f'{{ id: "{r}_clear_serves", permission: "allow", flows: ["ingress"], messages: ["declare_queryable", "reply"], '
            f'key_exprs: ["adl/@ARM@/clear_fault/{arm_id}"] }},',
            f'{{ id: "{r}_clear_asked", permission: "allow", flows: ["egress"], messages: ["query"], '
            f'key_exprs: ["adl/@ARM@/clear_fault/{arm_id}"] }},',
        ]
        subjects.append(f'{{ id: "{r}", cert_common_names: [{json.dumps(cn)}] }},')
        names = ", ".join(f'"{r}_{k}"' for k in ("state", "interest", "subscribes", "receives", "token", "clear_serves",
                                                 "clear_asked"))
        policies.append(f'{{ id: "{r}_policy", rules: [{names}], subjects: ["{r}"] }},')
    pad = "\n      "
    return {"// @ARM_RULES@": pad.join(rules), "// @ARM_SUBJECTS@": pad.join(subjects),
            "// @ARM_POLICIES@": pad.join(policies)}


def render(certs: Path, out: Path, listen: str = "tls/127.0.0.1:7447", connect: str = "tls/localhost:7447",
           arm: str = "xarm6", roles: tuple[str, ...] = (), arms: dict[str, str] | None = None) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    subs = {**arm_acl(arms or DEFAULT_ARMS), "@CERTS@": str(Path(certs).resolve()), "@LISTEN@": listen,
            "@CONNECT@": connect, "@ARM@": arm}
    written = {}
    for name in ("service", "arm", "ui", *roles):
        src = HERE / (f"{name}.json5" if name in ("service", "arm", "ui") else "ui.json5")
        text = src.read_text()
        if name not in ("service", "arm", "ui"):
            text = text.replace("@CERTS@/ui-key.pem", f"@CERTS@/{name}-key.pem").replace("@CERTS@/ui.pem", f"@CERTS@/{name}.pem")
        for k, v in subs.items():
            text = text.replace(k, v)
        path = out / f"{name}.json5"
        path.write_text(text)
        written[name] = path
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--certs", required=True, type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--listen", default="tls/127.0.0.1:7447")
    ap.add_argument("--connect", default="tls/localhost:7447")
    ap.add_argument("--arm", default="xarm6")
    ap.add_argument("--role", action="append", default=[], help="a client config for certificate NAME.pem")
    ap.add_argument("--arm-id", action="append", default=[], metavar="ID=CN",
                    help="an arm controller: its id and its certificate's common name (default arm0=adl-arm)")
    a = ap.parse_args(argv)
    arms = dict(x.split("=", 1) for x in a.arm_id) or None
    for name, p in render(a.certs, a.out, a.listen, a.connect, a.arm, tuple(a.role), arms).items():
        print(f"{name}: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
