"""Render the json5 deployment templates of service/deploy with real paths and endpoints.

    python -m service.deploy.render --certs /etc/adl-motion/certs --out /etc/adl-motion \
        --listen tls/127.0.0.1:7447 --connect tls/localhost:7447

writes service.json5, arm.json5, ui.json5 (and ``--role NAME`` client configs that use NAME.pem).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def render(certs: Path, out: Path, listen: str = "tls/127.0.0.1:7447", connect: str = "tls/localhost:7447",
           arm: str = "xarm6", roles: tuple[str, ...] = ()) -> dict[str, Path]:
    out.mkdir(parents=True, exist_ok=True)
    subs = {"@CERTS@": str(Path(certs).resolve()), "@LISTEN@": listen, "@CONNECT@": connect, "@ARM@": arm}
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
    a = ap.parse_args(argv)
    for name, p in render(a.certs, a.out, a.listen, a.connect, a.arm, tuple(a.role)).items():
        print(f"{name}: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
