"""``log plot FILE.mcap [--out DIR]``: PNG figures of a flight log, in the paper's style.

trajectory_3d.png (flown vs reference), trajectory_2d.png (top and side views), size.png,
thrusts.png (with the per-motor limit and the grasp/release instants), tracking_error.png.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from onboard.errors import ConfigError
from onboard.interface.limits import VehicleLimits

STYLE = {"font.family": "serif", "font.size": 9, "axes.grid": True, "grid.alpha": 0.3,
         "axes.spines.top": False, "axes.spines.right": False, "figure.dpi": 150,
         "legend.frameon": False, "lines.linewidth": 1.2}
MOTOR_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=Path, help="MCAP flight log")
    p.add_argument("--out", type=Path, default=None, help="output directory (default: beside the log)")


def run(args: argparse.Namespace) -> int:
    from onboard.service.flightlog import read_flight_log

    if not args.file.is_file():
        raise ConfigError(f"{args.file}: no such file")
    try:
        flog = read_flight_log(args.file)
    except Exception as exc:  # not an MCAP file at all
        raise ConfigError(f"{args.file}: not a readable flight log: {exc}") from None
    out = args.out or args.file.with_suffix("")
    written = plot_all(flog, out)
    if not written:
        raise ConfigError(f"{args.file}: no /state, /size or /thrusts data to plot")
    note = " (log truncated: the writer did not close it)" if flog.truncated else ""
    for path in written:
        print(path)
    print(f"{len(written)} figures in {out}{note}")
    return 0


def plot_all(flog, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    with plt.rc_context(STYLE):
        for fn in (_trajectory_3d, _trajectory_2d, _size, _thrusts, _tracking_error):
            fig = fn(flog, plt)
            if fig is not None:
                path = out / f"{fn.__name__.lstrip('_')}.png"
                fig.tight_layout()
                fig.savefig(path)
                plt.close(fig)
                written.append(path)
    return written


def _t0(flog) -> float:
    starts = [t.t_s[0] for t in flog.topics.values() if len(t)]
    return min(starts) if starts else 0.0


def _pos(flog):
    st, ref = flog["/state"], flog["/reference"]
    return (st.array("pos_enu_m") if len(st) else None,
            ref.array("pos_enu_m") if len(ref) else None)


def _trajectory_3d(flog, plt):
    p, r = _pos(flog)
    if p is None:
        return None
    fig = plt.figure(figsize=(4.5, 4))
    ax = fig.add_subplot(projection="3d")
    if r is not None:
        ax.plot(r[:, 0], r[:, 1], r[:, 2], "k--", lw=0.9, label="reference")
    ax.plot(p[:, 0], p[:, 1], p[:, 2], color="tab:blue", label="flown")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]")
    equal_axes_3d(ax, p if r is None else np.vstack([p, r]))
    ax.legend(loc="upper left")
    return fig


def equal_axes_3d(ax, points_m: np.ndarray, min_span_m: float = 0.5) -> float:
    """One metre is as long on every axis: a cube around the points (at least ``min_span_m``
    wide), so a few millimetres of noise on a still axis do not fill the plot. Returns the span."""
    finite = points_m[np.all(np.isfinite(points_m), axis=1)]
    lo, hi = (finite.min(axis=0), finite.max(axis=0)) if len(finite) else (np.zeros(3), np.zeros(3))
    centre, span = (lo + hi) / 2.0, max(float(np.max(hi - lo)), min_span_m)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre):
        setter(c - span / 2.0, c + span / 2.0)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    return span


def _trajectory_2d(flog, plt):
    p, r = _pos(flog)
    if p is None:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(7, 3))
    for ax, (i, j, name) in zip(axes, ((0, 1, "top view"), (0, 2, "side view"))):
        if r is not None:
            ax.plot(r[:, i], r[:, j], "k--", lw=0.9, label="reference")
        ax.plot(p[:, i], p[:, j], color="tab:blue", label="flown")
        ax.set(xlabel="xyz"[i] + " [m]", ylabel="xyz"[j] + " [m]", title=name)
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend()
    return fig


def _size(flog, plt):
    s = flog["/size"]
    if not len(s):
        return None
    lim = VehicleLimits()
    t = s.t_s - _t0(flog)
    fig, ax = plt.subplots(figsize=(5, 2.6))
    ax.plot(t, s.array("target_m"), "k--", lw=0.9, label="target")
    ax.plot(t, s.array("size_m"), color="tab:blue", label="measured")
    for value, name in ((lim.size_min_m, "S"), (lim.size_max_m, "L")):
        ax.axhline(value, color="grey", lw=0.6, ls=":")
        ax.text(t[0], value, f" {name} size", va="bottom", fontsize=7, color="grey")
    ax.set(xlabel="t [s]", ylabel="size [m]")
    ax.legend(loc="center right")
    return fig


def _payload_changes(flog):
    """(t_s, attached) at every change of the /payload attached flag."""
    pl = flog["/payload"]
    changes, last = [], None
    for m in pl.messages:
        if m.get("attached") != last and last is not None:
            changes.append((m["t_s"], bool(m.get("attached"))))
        last = m.get("attached")
    return changes


def _thrusts(flog, plt):
    th = flog["/thrusts"]
    if not len(th):
        return None
    t0 = _t0(flog)
    f = th.array("thrusts_n")
    t = th.t_s - t0
    fig, ax = plt.subplots(figsize=(5, 2.8))
    for i in range(4):
        ax.plot(t, f[:, i], color=MOTOR_COLOURS[i], label=f"motor {i + 1}")
    limit = VehicleLimits().max_motor_thrust_n
    ax.axhline(limit, color="k", ls="--", lw=0.9)
    ax.text(t[0], limit, f" limit {limit:g} N", va="bottom", fontsize=7)
    for ts, attached in _payload_changes(flog):
        ax.axvline(ts - t0, color="grey", lw=0.8, ls=":")
        ax.text(ts - t0, limit, "grasp " if attached else "release ",
                rotation=90, va="top", ha="right", fontsize=7, color="grey")
    ax.set(xlabel="t [s]", ylabel="thrust [N]")
    ax.legend(ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=7)
    return fig


def _tracking_error(flog, plt):
    st, ref = flog["/state"], flog["/reference"]
    if not len(st) or not len(ref):
        return None
    ts, tr = st.t_s, ref.t_s
    p, r = st.array("pos_enu_m"), ref.array("pos_enu_m")
    order = np.argsort(tr)
    r_at = np.column_stack([np.interp(ts, tr[order], r[order, k]) for k in range(3)])
    err = np.linalg.norm(p - r_at, axis=1)
    t = ts - _t0(flog)
    fig, ax = plt.subplots(figsize=(5, 2.6))
    ax.plot(t, err, color="tab:red")
    ax.set(xlabel="t [s]", ylabel="position error [m]",
           title=f"mean {np.nanmean(err):.4f} m, max {np.nanmax(err):.4f} m")
    return fig
