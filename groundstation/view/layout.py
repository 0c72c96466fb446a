"""The repository's Foxglove layout (``docs/foxglove_layout.json``): 3D view, size, thrusts with
the 6.5 N line, tracking error, mission state, link health, event log.

Each panel's configuration is made with foxglove-sdk's layout model (``foxglove.layouts``: the
app's own field names); they are assembled into the file the app exports and imports
("Layouts" menu -> "Import from file..."): ``configById`` + a ``layout`` split tree. The topics
are those of a flight log and of ``ringrotor-gs view`` alike (docs/flightlog.md), so one layout
serves both. ``python -m groundstation.view.layout`` rewrites the file; ``--check`` compares.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

LAYOUT_FILE = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"
MOTOR_COLOURS = ("#4e98e2", "#f5774d", "#61cbff", "#f7df71")


def _cfg(model) -> dict:
    return json.loads(model.to_json())


def panels() -> dict[str, dict]:
    """Panel id -> configuration (ids are ``<classic panel type>!<name>``)."""
    import foxglove.layouts as fl

    def plot(title, series, y_label, **kw):
        return _cfg(fl.PlotConfig(paths=series, show_legend=True, legend_display="top", x_axis_val="timestamp",
                                  y_axis_label=y_label, is_synced=True, **kw)) | {"title": title}

    def s(path, label, color=None, **kw):
        return fl.PlotSeries(value=path, label=label, enabled=True, timestamp_method="receiveTime", color=color, **kw)

    def st(path, label):
        return fl.StateTransitionsSeries(value=path, label=label, enabled=True, timestamp_method="receiveTime")

    scene_topics = {t: fl.BaseRendererSceneUpdateTopicSettings(visible=True, show_outlines=True)
                    for t in ("/scene", "/path", "/world")}
    three_d = fl.ThreeDeeConfig(
        follow_tf="world", fixed_frame="world", follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=6.0, perspective=True, phi=55.0, theta_offset=-40.0,
                                            target=(0.0, 0.0, 0.8), target_offset=(0.0, 0.0, 0.0),
                                            target_orientation=(0.0, 0.0, 0.0, 1.0), fovy=45.0, near=0.01,
                                            far=200.0),
        topics=scene_topics,
        layers={"grid": fl.BaseRendererGridLayerSettings(visible=True, frame_id="world", size=10, divisions=20,
                                                         line_width=1, color="#248eff40",
                                                         position=(0.0, 0.0, 0.0), rotation=(0.0, 0.0, 0.0))},
        scene=fl.BaseRendererSceneSettings(enable_stats=False, label_scale_factor=1.0))
    return {
        "3D!flight": _cfg(three_d) | {"title": "flight (world ENU)"},
        "Plot!size": plot("ring size", [s("/size.size_m", "measured", "#4e98e2"),
                                        s("/size.target_m", "target", "#f5774d", line_style="dashed")], "size [m]",
                          min_y_value=0.27, max_y_value=0.43),
        "Plot!thrusts": plot("rotor thrusts", [s(f"/thrusts.thrusts_n[{i}]", f"motor {i + 1}", c)
                                               for i, c in enumerate(MOTOR_COLOURS)]
                             + [s("/limits.thrust_max_n", "limit 6.5 N", "#ff0000", line_style="dashed")],
                             "thrust [N]", min_y_value=0.0),
        "Plot!tracking": plot("tracking error", [s("/tracking.error_m", "|p - p_ref|", "#61cbff")], "error [m]",
                              min_y_value=0.0),
        "StateTransitions!mission": _cfg(fl.StateTransitionsConfig(
            paths=[st("/mission_status.state", "mission"), st("/mission_status.step_name", "step"),
                   st("/links.mavlink.state", "MAVLink"), st("/links.servo.state", "servo link")],
            is_synced=True, show_points=False)) | {"title": "mission and links"},
        "RosOut!events": _cfg(fl.LogConfig(topic_to_render="/log", min_log_level=1, show_level=True, show_time=True,
                                           show_name=True, search_terms=[])) | {"title": "events"},
    }


def build() -> dict:
    return {
        "configById": panels(),
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1.0},
        "layout": {
            "direction": "row", "splitPercentage": 55,
            "first": {"direction": "column", "splitPercentage": 70, "first": "3D!flight",
                      "second": "RosOut!events"},
            "second": {"direction": "column", "splitPercentage": 50,
                       "first": {"direction": "column", "splitPercentage": 50, "first": "Plot!size",
                                 "second": "Plot!thrusts"},
                       "second": {"direction": "column", "splitPercentage": 50, "first": "Plot!tracking",
                                  "second": "StateTransitions!mission"}},
        },
    }


def topics_used(layout: dict) -> set[str]:
    """Every topic a layout's panels read (message paths, 3D topics, the log panel's topic)."""
    used = set()
    for cfg in layout["configById"].values():
        for series in cfg.get("paths", []):
            used.add(re.match(r"(/[^.{\[]+)", series["value"]).group(1))
        used.update(cfg.get("topics", {}))
        if "topicToRender" in cfg:
            used.add(cfg["topicToRender"])
    return used


def main(argv=None) -> int:
    from groundstation.view.schemagen import generated_file_main

    return generated_file_main("python -m groundstation.view.layout", __doc__, LAYOUT_FILE, build, argv)


if __name__ == "__main__":
    sys.exit(main())
