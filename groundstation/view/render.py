"""Draw a flight log's Foxglove scene (``/tf``, ``/scene``, ``/path``, ``/world``) with matplotlib:
a check of the scene's geometry and frames without Foxglove (``ringrotor-gs view --log F
--snapshot PNG``). Only the messages are used: primitives in a body frame are placed with the
``/tf`` transform in force, as Foxglove does."""
from __future__ import annotations

import bisect
from pathlib import Path

import numpy as np

from onboard.frames import rotmat_from_quat


def _rot(q: dict) -> np.ndarray:
    """A Foxglove quaternion {x, y, z, w} as a rotation matrix."""
    return rotmat_from_quat(np.array([q["w"], q["x"], q["y"], q["z"]]))


def _v(d: dict) -> np.ndarray:
    return np.array([d["x"], d["y"], d["z"]], dtype=float)


_CUBE = np.array([[sx, sy, sz] for sx in (-.5, .5) for sy in (-.5, .5) for sz in (-.5, .5)])
_RING = np.array([[np.cos(a) / 2, np.sin(a) / 2, sz] for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)
                  for sz in (-.5, .5)])


def _hull(points2: np.ndarray) -> np.ndarray:
    """Convex hull (monotone chain) of 2-D points."""
    pts = sorted(map(tuple, np.round(points2, 9)))
    if len(pts) < 3:
        return np.array(pts)

    def half(seq):
        out = []
        for p in seq:
            while len(out) >= 2 and np.cross(np.subtract(out[-1], out[-2]), np.subtract(p, out[-2])) <= 0:
                out.pop()
            out.append(p)
        return out[:-1]
    return np.array(half(pts) + half(pts[::-1]))


def entity_shapes(entity: dict, frame_pose) -> list[tuple[str, np.ndarray, dict]]:
    """("poly" (N,3) corners | "line" (N,3) points, colour) of an entity, in the world frame."""
    r_f, p_f = frame_pose
    out = []

    def place(prim, template):
        r = _rot(prim["pose"]["orientation"])
        local = (template * _v(prim["size"])) @ r.T + _v(prim["pose"]["position"])
        return local @ r_f.T + p_f

    for c in entity.get("cubes", []):
        out.append(("poly", place(c, _CUBE), c["color"]))
    for c in entity.get("cylinders", []):
        out.append(("poly", place(c, _RING), c["color"]))
    for c in entity.get("spheres", []):
        out.append(("poly", place(c, _RING), c["color"]))
    for ln in entity.get("lines", []):
        pts = np.array([_v(p) for p in ln["points"]])
        if len(pts):
            out.append(("line", pts @ r_f.T + p_f, ln["color"]))
    return out


class SceneAt:
    """The scene of a flight log at a log time: the latest message per topic before it."""

    def __init__(self, flog):
        self.flog = flog
        self.tf = flog["/tf"]

    def frame_pose(self, frame: str, t_ns: int):
        if frame == "world":
            return np.eye(3), np.zeros(3)
        i = bisect.bisect_right(self.tf.log_time_ns, t_ns) - 1
        for msg in reversed(self.tf.messages[: max(i, 0) + 1]):
            for tr in msg["transforms"]:
                if tr["child_frame_id"] == frame:
                    return _rot(tr["rotation"]), _v(tr["translation"])
        return None

    def entities(self, topic: str, t_ns: int) -> list[dict]:
        """The entities of a SceneUpdate topic at ``t_ns`` as Foxglove keeps them: each message's
        deletions, then its entities replacing those of the same id."""
        tp = self.flog[topic]
        kept: dict[str, dict] = {}
        for lt, msg in zip(tp.log_time_ns, tp.messages):
            if lt > t_ns:
                break
            for d in msg.get("deletions", []):
                if d["type"] == 1:
                    kept.clear()
                else:
                    kept.pop(d["id"], None)
            for ent in msg["entities"]:
                kept[ent["id"]] = ent
        return list(kept.values())

    def shapes(self, t_ns: int) -> list:
        out = []
        for topic in ("/world", "/path", "/scene"):
            for ent in self.entities(topic, t_ns):
                pose = self.frame_pose(ent["frame_id"], t_ns)
                if pose is not None:
                    out += entity_shapes(ent, pose)
        return out


def snapshot(flog, out_png: Path, times_frac=(0.25, 0.5, 0.75)) -> Path:
    """Top (x-y) and side (x-z) views at a few instants of the flight, plus a close-up of the
    vehicle at the middle one, drawn from the log's Foxglove messages alone."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = SceneAt(flog)
    t = flog["/scene"].log_time_ns
    if not t:
        raise ValueError("the log has no /scene messages")
    stamps = [t[min(int(f * (len(t) - 1)), len(t) - 1)] for f in times_frac]
    fig, axes = plt.subplots(len(stamps), 3, figsize=(15, 4.6 * len(stamps)))
    axes = np.atleast_2d(axes)
    for row, t_ns in zip(axes, stamps):
        shapes = scene.shapes(t_ns)
        frames = [tr["child_frame_id"] for tr in scene.tf.messages[0]["transforms"]] if scene.tf.messages else []
        pose = scene.frame_pose(frames[0], t_ns) if frames else None
        centre = pose[1] if pose is not None else np.zeros(3)
        for ax, (i, j), title, zoom in zip(row, ((0, 1), (0, 2), (0, 1)), ("top x-y (ENU)", "side x-z", "vehicle, top"),
                                           (False, False, True)):
            for kind, pts, col in shapes:
                rgba = (col["r"], col["g"], col["b"], max(col["a"], 0.25))
                if kind == "poly":
                    hull = _hull(pts[:, [i, j]])
                    ax.fill(hull[:, 0], hull[:, 1], color=rgba, lw=0.3, ec="k")
                else:
                    ax.plot(pts[:, i], pts[:, j], color=rgba, lw=1.2)
            ax.set_aspect("equal")
            ax.set_title(f"{title}, t = {(t_ns - t[0]) / 1e9:.1f} s")
            ax.set_xlabel("xyz"[i] + " [m]")
            ax.set_ylabel("xyz"[j] + " [m]")
            if zoom:
                ax.set_xlim(centre[i] - 0.3, centre[i] + 0.3)
                ax.set_ylim(centre[j] - 0.3, centre[j] + 0.3)
            ax.grid(alpha=0.3)
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=80)
    plt.close(fig)
    return out_png
