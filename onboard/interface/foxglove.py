"""Foxglove's well-known messages as plain JSON-ready dicts (no foxglove-sdk needed).

The JSON Schemas come from ``foxglove_schemas.json`` beside this file, derived from foxglove-sdk's
own definitions (groundstation/view/schemagen.py). Frames: ``world`` is ENU z-up; a vehicle's body
frame is ``<vehicle_id>/body`` (FLU). Foxglove quaternions are {x, y, z, w}; ours are [w, x, y, z].
"""
from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

SCHEMA_FILE = Path(__file__).with_name("foxglove_schemas.json")
WORLD_FRAME = "world"

FRAME_TRANSFORMS = "foxglove.FrameTransforms"
SCENE_UPDATE = "foxglove.SceneUpdate"
LOG = "foxglove.Log"

# foxglove.Log.Level
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5
# foxglove.LinePrimitive.Type
LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2


@lru_cache(maxsize=None)
def schema_bytes(name: str) -> bytes:
    """The JSON Schema of a well-known message (``foxglove.SceneUpdate``) as bytes."""
    schemas = json.loads(SCHEMA_FILE.read_text())
    if name not in schemas:
        raise KeyError(f"no JSON schema for {name!r} in {SCHEMA_FILE.name}")
    return json.dumps(schemas[name], separators=(",", ":")).encode()


def body_frame(vehicle_id: str) -> str:
    return f"{vehicle_id}/body"


def stamp(t_ns: int) -> dict:
    return {"sec": int(t_ns) // 1_000_000_000, "nsec": int(t_ns) % 1_000_000_000}


def vec(x, y=None, z=None) -> dict:
    if y is None:
        x, y, z = x
    return {"x": round(float(x), 4), "y": round(float(y), 4), "z": round(float(z), 4)}


def quat(q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> dict:
    w, x, y, z = (float(v) for v in q_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def pose(pos=(0.0, 0.0, 0.0), q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> dict:
    return {"position": vec(pos), "orientation": quat(q_wxyz)}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def cube(pos, size, rgba, q_wxyz=(1.0, 0.0, 0.0, 0.0)) -> dict:
    return {"pose": pose(pos, q_wxyz), "size": vec(size), "color": color(*rgba)}


def cylinder(pos, diameter_m: float, height_m: float, rgba) -> dict:
    return {"pose": pose(pos), "size": vec(diameter_m, diameter_m, height_m), "bottom_scale": 1.0,
            "top_scale": 1.0, "color": color(*rgba)}


def sphere(pos, diameter_m: float, rgba) -> dict:
    return {"pose": pose(pos), "size": vec(diameter_m, diameter_m, diameter_m), "color": color(*rgba)}


def points3(points) -> list[dict]:
    """(N, 3) points as Foxglove Point3s, rounded to 0.1 mm (one numpy pass: long paths are cheap)."""
    arr = np.round(np.asarray(points, dtype=float).reshape(-1, 3), 4)
    return [{"x": x, "y": y, "z": z} for x, y, z in arr.tolist()]


def line(points, rgba, thickness_px: float = 2.0, kind: int = LINE_STRIP) -> dict:
    return {"type": kind, "pose": pose(), "thickness": thickness_px, "scale_invariant": True,
            "points": points3(points), "color": color(*rgba), "colors": [], "indices": []}


def text(pos, label: str, rgba=(1.0, 1.0, 1.0, 1.0), font_px: float = 14.0) -> dict:
    return {"pose": pose(pos), "billboard": True, "font_size": font_px, "scale_invariant": True,
            "color": color(*rgba), "text": label}


def entity(t_ns: int, entity_id: str, frame_id: str = WORLD_FRAME, *, frame_locked: bool = False,
           metadata: dict | None = None, cubes=(), cylinders=(), spheres=(), lines=(), texts=()) -> dict:
    return {"timestamp": stamp(t_ns), "frame_id": frame_id, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked,
            "metadata": [{"key": k, "value": str(v)} for k, v in (metadata or {}).items()],
            "arrows": [], "cubes": list(cubes), "spheres": list(spheres), "cylinders": list(cylinders),
            "lines": list(lines), "triangles": [], "texts": list(texts), "models": []}


def scene_update(entities, deletions=()) -> dict:
    return {"deletions": list(deletions), "entities": list(entities)}


def frame_transform(t_ns: int, parent: str, child: str, pos, q_wxyz) -> dict:
    return {"timestamp": stamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])},
            "rotation": quat(q_wxyz)}


def frame_transforms(*transforms: dict) -> dict:
    return {"transforms": list(transforms)}


def log_message(t_ns: int, level: int, message: str, name: str, file: str = "", line_no: int = 0) -> dict:
    return {"timestamp": stamp(t_ns), "level": level, "message": message, "name": name, "file": file,
            "line": line_no}


def log_level(kind: str) -> int:
    """foxglove.Log level of an event kind (loop events and mission events alike)."""
    kind = str(kind)
    if kind in ("estop", "killed"):
        return FATAL
    if kind in ("fault", "mission_failed", "motor_degraded", "fallback", "gs_lost", "lost"):
        return ERROR
    if kind in ("mission_rejected", "mission_aborted", "override", "state_lost", "unknown"):
        return WARNING
    return INFO
