#!/usr/bin/env python3
"""Make the Zenoh TLS/mTLS certificates of a deployment (needs the openssl command).

    deploy/zenoh/make_certs.py --out /etc/ringrotor/zenoh --vehicle rr1 --host 192.168.1.20 \\
        --ground-station gs1 --ground-station gs2

writes ca.pem/ca.key (made once, then reused to add names; keep ca.key offline), <vehicle>.pem/.key (valid for every --host, plus
127.0.0.1 and localhost) and <ground-station>.pem/.key (common name = the name the
``[zenoh.access]`` rules use). See docs/security.md.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a source checkout

from onboard.comms.certs import make_deployment  # noqa: E402
from onboard.errors import RingRotorError  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True, help="output directory (created)")
    ap.add_argument("--vehicle", action="append", default=[], help="vehicle id (repeatable)")
    ap.add_argument("--ground-station", action="append", default=[], help="ground-station name (repeatable)")
    ap.add_argument("--host", action="append", default=[],
                    help="address or DNS name the vehicles listen at (repeatable)")
    args = ap.parse_args(argv)
    if not args.vehicle and not args.ground_station:
        ap.error("give at least one --vehicle or --ground-station")
    try:
        made = make_deployment(args.out, args.vehicle, args.ground_station,
                               [*args.host, "127.0.0.1", "localhost"])
    except RingRotorError as exc:
        print(f"make_certs: error: {exc}", file=sys.stderr)
        return 2
    for name, pair in made.items():
        print(f"{name:16s} {pair.certificate}  {pair.private_key}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
