"""The ``mocap`` preflight check of ``ringrotor-onboard check``: the mocap system streams the
configured rigid body, at the configured rate, without dropouts, frozen frames or jumps."""
from __future__ import annotations

import time


def check_mocap(target) -> tuple:
    from onboard.mocap.monitor import MocapMonitor
    from onboard.mocap.source import MocapState, open_source
    from onboard.service.check import Verdict

    cfg = target.cfg.mocap
    if not cfg.enabled:
        return Verdict.PASS, "mocap disabled: the autopilot's estimate comes from its own sensors"
    monitor, samples = MocapMonitor(cfg), []
    src = open_source(cfg)

    def on_sample(s):
        monitor.check(s)
        samples.append(s)

    t0 = time.monotonic()
    listen_s = min(target.timeout_s, 2.0)
    src.start(on_sample)
    try:
        while time.monotonic() - t0 < target.timeout_s and not samples and src.state is not MocapState.ERROR:
            time.sleep(0.02)
        first = time.monotonic()
        while samples and time.monotonic() - first < listen_s and src.state is not MocapState.ERROR:
            time.sleep(0.02)
        stats = src.stats()
    finally:
        src.close()
    where = f"{cfg.system} {cfg.host}:{cfg.server_port}"
    if src.state is MocapState.ERROR or stats.get("error") and not samples:
        return Verdict.FAIL, f"{where}: {stats.get('error') or 'error'}"
    if not samples:
        return Verdict.FAIL, f"no frames of {cfg.body!r} from {where} within {target.timeout_s:g} s"
    c = monitor.counters
    span = samples[-1].t_rx_s - samples[0].t_rx_s
    rate = (len(samples) - 1) / span if span > 0 else 0.0
    text = (f"{where} {stats.get('server', '')}: {cfg.body!r} at {rate:.0f} Hz, {c.good_frames} good frames, "
            f"{c.dropouts} dropouts, {c.frozen_frames} frozen, {c.jumps} jumps")
    if c.good_frames == 0:
        return Verdict.FAIL, text + " (the body is not tracked: markers hidden?)"
    last = next((s for s in reversed(samples) if s.tracked), None)
    if last is not None:
        text += f", at ENU {[round(float(v), 3) for v in last.pos_enu_m]} m"
    if c.dropouts or c.frozen_frames or c.jumps or rate < 0.8 * cfg.rate_hz:
        return Verdict.WARN, text
    return Verdict.PASS, text
