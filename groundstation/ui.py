"""Terminal rendering with rich: mission progress and the telemetry dashboard."""
from __future__ import annotations

import time

from rich.console import Console, Group
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from rich.text import Text

from onboard.interface.limits import VehicleLimits
from onboard.interface.schemas import Event, Mission, MissionStatus, Telemetry

MOTOR_LIMIT_N = VehicleLimits().max_motor_thrust_n


class MissionProgress:
    """A progress bar of one mission (progress_frac, step name) with events printed above it."""

    def __init__(self, mission: Mission, console: Console | None = None):
        self.console = console or Console()
        self._progress = Progress(TextColumn("{task.description}"), BarColumn(),
                                  TextColumn("{task.percentage:>3.0f} %"), TimeElapsedColumn(),
                                  console=self.console, transient=False)
        self._task = self._progress.add_task(f"{mission.mission_id}: sending", total=1.0)
        self._mission_id = mission.mission_id

    def status(self, s: MissionStatus) -> None:
        self._progress.update(self._task, completed=min(max(s.progress_frac, 0.0), 1.0),
                              description=escape(f"{self._mission_id}: step {s.step_index} "
                                                 f"{s.step_name} ({s.state.value})"))

    def event(self, e: Event) -> None:
        self._progress.console.print(event_line(e), markup=False, highlight=False)

    def __enter__(self) -> "MissionProgress":
        self._progress.start()
        return self

    def __exit__(self, *exc) -> None:
        self._progress.stop()


def event_line(e: Event) -> str:
    return f"{e.t_s:9.2f}  {e.vehicle_id} {e.kind.value}" + (f": {e.message}" if e.message else "")


def _v(xs, fmt: str = "{:+.2f}") -> str:
    return " ".join(fmt.format(x) for x in xs)


def _bar(value: float, limit: float, width: int = 12) -> str:
    n = int(round(width * min(max(value / limit, 0.0), 1.0))) if limit > 0 else 0
    colour = "red" if value >= 0.95 * limit else "green"
    return f"[{colour}]{'█' * n}{'·' * (width - n)}[/] {value:4.2f} N"


def vehicle_table(t: Telemetry, age_s: float) -> Table:
    """One vehicle's dashboard panel."""
    tab = Table(title=escape(f"{t.vehicle_id}  (t = {t.t_s:.2f} s, {age_s * 1e3:.0f} ms ago)"),
                show_header=False, title_justify="left", expand=False)
    tab.add_column(style="bold")
    tab.add_column()
    m, b, p = t.mission, t.battery, t.payload
    tab.add_row("position ENU (m)", _v(t.pose.pos_enu_m))
    tab.add_row("velocity ENU (m/s)", _v(t.vel_enu_m_s))
    tab.add_row("attitude wxyz", _v(t.pose.quat_wxyz, "{:+.3f}"))
    tab.add_row("size (m)", f"{t.size_m:.3f} -> {t.size_target_m:.3f}")
    for i, f in enumerate(t.thrusts_n):
        tab.add_row(f"motor {i + 1}", _bar(f, MOTOR_LIMIT_N))
    tab.add_row("battery", f"{b.voltage_v:.2f} V  {100 * b.remaining_frac:.0f} %")
    tab.add_row("payload", (f"attached {p.mass_kg:.3f} kg" if p.attached else "none")
                + (f" (estimate {p.mass_estimate_kg:.3f} kg)" if p.mass_estimate_kg is not None else ""))
    tab.add_row("mission", escape(f"{m.mission_id or '-'} [{m.state.value}] step {m.step_index} "
                           f"{m.step_name}  {100 * m.progress_frac:.0f} %"))
    tab.add_row("links", f"mavlink {t.mavlink.state} (rx {t.mavlink.rx}, err {t.mavlink.errors})  "
                         f"servo {t.servo.state} (rx {t.servo.rx}, err {t.servo.errors})  "
                         f"mocap {t.mocap.state} (rx {t.mocap.rx}, err {t.mocap.errors})")
    tab.add_row("solver", f"{t.solver.controller} {t.solver.status} {t.solver.solve_ms:.2f} ms")
    return tab


def dashboard(latest: dict[str, tuple[float, Telemetry]], events: list[Event]) -> Group:
    """Every vehicle's panel and the last events; ``latest`` maps id -> (received at, sample)."""
    now = time.monotonic()
    parts = [vehicle_table(t, now - at) for _, (at, t) in sorted(latest.items())]
    if not parts:
        parts.append("waiting for telemetry...")
    if events:
        parts.append(Text("\n".join(event_line(e) for e in events[-8:])))
    return Group(*parts)
