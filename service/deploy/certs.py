"""Generate a private CA and per-role certificates for the TLS deployment (docs/SECURITY.md).

    python -m service.deploy.certs --out /etc/adl-motion/certs            # CA + service, arm, ui
    python -m service.deploy.certs --out DIR --role ui-kitchen-tablet     # one more UI client

Uses the ``openssl`` command line (EC P-256 keys, SAN DNS:localhost + IP:127.0.0.1 by default,
``--san`` for a real host). The certificate's common name (CN) is what ``access_control`` matches:
``adl-service``, ``adl-arm``, ``adl-ui`` (see service/deploy/service.json5). Keep ``ca-key.pem`` offline.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

ROLES = {"service": "adl-service", "arm": "adl-arm", "ui": "adl-ui"}


def _run(*args: str) -> None:
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def make_ca(out: Path, name: str = "ca", cn: str = "adl-motion-ca", days: int = 825) -> tuple[Path, Path]:
    if shutil.which("openssl") is None:
        raise RuntimeError("the openssl command is needed (apt-get install openssl)")
    out.mkdir(parents=True, exist_ok=True)
    key, cert = out / f"{name}-key.pem", out / f"{name}.pem"
    _run("openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(cert), "-days", str(days), "-subj", f"/CN={cn}",
         "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    key.chmod(0o600)
    return cert, key


def make_cert(out: Path, name: str, cn: str, ca: tuple[Path, Path], san: str = "DNS:localhost,IP:127.0.0.1",
              days: int = 825) -> tuple[Path, Path]:
    """``name.pem`` / ``name-key.pem`` signed by ``ca`` (cert, key), usable as TLS server and client."""
    key, csr, cert, ext = out / f"{name}-key.pem", out / f"{name}.csr", out / f"{name}.pem", out / f"{name}.ext"
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=critical,CA:FALSE\n"
                   "keyUsage=critical,digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n")
    _run("openssl", "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={cn}")
    _run("openssl", "x509", "-req", "-in", str(csr), "-CA", str(ca[0]), "-CAkey", str(ca[1]), "-CAcreateserial",
         "-out", str(cert), "-days", str(days), "-extfile", str(ext))
    csr.unlink()
    ext.unlink()
    key.chmod(0o600)
    return cert, key


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--role", action="append", help="extra certificate NAME (CN = NAME) signed by the existing CA")
    ap.add_argument("--san", default="DNS:localhost,IP:127.0.0.1")
    a = ap.parse_args(argv)
    ca = (a.out / "ca.pem", a.out / "ca-key.pem")
    if not ca[0].exists():
        make_ca(a.out)
        for name, cn in ROLES.items():
            make_cert(a.out, name, cn, ca, a.san)
    for extra in a.role or []:
        make_cert(a.out, extra, extra, ca, a.san)
    print(f"certificates in {a.out}: " + ", ".join(sorted(p.name for p in a.out.glob("*.pem"))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
