"""X.509 material for Zenoh TLS/mTLS, made with the ``openssl`` command (no Python dependency).

One CA signs every certificate. A ground station is identified by its certificate's common
name (the access-control rules key on it); a listener's certificate also names the hosts it
is reached at (``tls/127.0.0.1:P`` needs the IP address in subjectAltName). EC P-256 keys,
PKCS#8 PEM, private keys created with mode 0600. ``deploy/zenoh/make_certs.py`` is the CLI.
"""
from __future__ import annotations

import ipaddress
import logging
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from onboard.errors import ConfigError

log = logging.getLogger(__name__)

_KEY_ARGS = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
OPENSSL_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class CertPair:
    certificate: Path
    private_key: Path


def _openssl(*args: str) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise ConfigError("the openssl command is needed to make certificates (apt install openssl)")
    try:
        res = subprocess.run([exe, *args], capture_output=True, text=True, timeout=OPENSSL_TIMEOUT_S,
                             umask=0o077)  # keys are never readable by others, not even briefly
    except subprocess.TimeoutExpired:
        raise ConfigError(f"openssl {args[0]} did not finish within {OPENSSL_TIMEOUT_S:g} s") from None
    if res.returncode != 0:
        last = (res.stderr.strip().splitlines() or ["?"])[-1]
        raise ConfigError(f"openssl {args[0]} failed: {last}")


def _subject(common_name: str) -> str:
    if not common_name or any(c in common_name for c in "/=\\+,\n"):
        raise ConfigError(f"common name {common_name!r}: no '/', '=', '\\', '+', ',' or newline")
    return f"/CN={common_name}"


def _public(path: Path) -> None:
    os.chmod(path, 0o644)


def make_ca(out_dir: Path, name: str = "ringrotor-ca", days: int = 3650) -> CertPair:
    """A self-signed CA (``ca.pem``, ``ca.key``) in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    pair = CertPair(out_dir / "ca.pem", out_dir / "ca.key")
    _openssl("req", "-x509", *_KEY_ARGS, "-keyout", str(pair.private_key),
             "-out", str(pair.certificate), "-days", str(days), "-subj", _subject(name),
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    _public(pair.certificate)
    return pair


def _alt_names(hosts: list[str]) -> str:
    names = []
    for h in hosts:
        try:
            names.append(f"IP:{ipaddress.ip_address(h)}")
        except ValueError:
            names.append(f"DNS:{h}")
    return ",".join(names)


def make_cert(ca: CertPair, out_dir: Path, common_name: str, hosts: list[str] | None = None,
              days: int = 825, file_stem: str | None = None) -> CertPair:
    """A certificate for ``common_name`` signed by ``ca``, usable for both TLS client and
    server auth. ``hosts``: DNS names / IP addresses the holder listens at (subjectAltName)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = file_stem or common_name
    pair = CertPair(out_dir / f"{stem}.pem", out_dir / f"{stem}.key")
    ext = ["basicConstraints=critical,CA:FALSE", "keyUsage=critical,digitalSignature",
           "extendedKeyUsage=serverAuth,clientAuth"]
    if hosts:
        ext.append(f"subjectAltName={_alt_names(hosts)}")
    with tempfile.TemporaryDirectory() as tmp:
        csr, extfile = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        extfile.write_text("\n".join(ext) + "\n")
        _openssl("req", "-new", *_KEY_ARGS, "-keyout", str(pair.private_key), "-out", str(csr),
                 "-subj", _subject(common_name))
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca.certificate),
                 "-CAkey", str(ca.private_key), "-set_serial", str(int.from_bytes(os.urandom(8), "big")),
                 "-days", str(days), "-out", str(pair.certificate), "-extfile", str(extfile))
    _public(pair.certificate)
    return pair


def make_deployment(out_dir: Path, vehicles: list[str], ground_stations: list[str],
                    vehicle_hosts: list[str] | None = None) -> dict[str, CertPair]:
    """One certificate per vehicle (CN = vehicle id, valid for ``vehicle_hosts``, default
    127.0.0.1 and localhost) and per ground station (CN = its name), signed by the CA in
    ``out_dir`` (made first when absent). An existing name is never overwritten."""
    ca = CertPair(out_dir / "ca.pem", out_dir / "ca.key")
    if not (ca.certificate.is_file() and ca.private_key.is_file()):
        ca = make_ca(out_dir)
    for name in (*vehicles, *ground_stations):
        if (out_dir / f"{name}.key").exists():
            raise ConfigError(f"{out_dir / name}.key exists: refusing to replace it")
    made = {"ca": ca}
    hosts = vehicle_hosts or ["127.0.0.1", "localhost"]
    for name in vehicles:
        made[name] = make_cert(ca, out_dir, name, hosts)
    for name in ground_stations:
        made[name] = make_cert(ca, out_dir, name, hosts=None)
    log.info("certificates for %s written to %s", ", ".join([*vehicles, *ground_stations]), out_dir)
    return made


def common_name(certificate: Path | str) -> str | None:
    """The subject common name of a PEM certificate, None when it cannot be read."""
    exe = shutil.which("openssl")
    if exe is None:
        return None
    try:
        res = subprocess.run([exe, "x509", "-noout", "-subject", "-nameopt", "RFC2253", "-in",
                              str(certificate)], capture_output=True, text=True,
                             timeout=OPENSSL_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired):
        return None
    for part in res.stdout.strip().removeprefix("subject=").split(","):
        if part.strip().startswith("CN="):
            return part.strip()[3:]
    return None
