"""The payload object catalogue (``objects.toml`` beside this file) and inertia formulas."""
from __future__ import annotations

import functools
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from onboard.errors import ConfigError

CATALOGUE_PATH = Path(__file__).with_name("objects.toml")
SHAPES = ("box", "cylinder", "ellipsoid")


@dataclass(frozen=True)
class PayloadObject:
    object_id: str
    shape: str
    dimensions_m: tuple[float, float, float]  # full extents (x, y, z), z vertical
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]  # principal, about the object's own COG
    description: str = ""


def shape_inertia(shape: str, dimensions_m, mass_kg: float) -> tuple[float, float, float]:
    """Principal inertia about the COG of a solid box, z-axis cylinder or ellipsoid."""
    x, y, z = dimensions_m
    if shape == "box":
        k = mass_kg / 12.0
        return (k * (y * y + z * z), k * (x * x + z * z), k * (x * x + y * y))
    if shape == "cylinder":
        r2 = (x / 2.0) ** 2  # diameter x (= y), axis z
        side = mass_kg * (3.0 * r2 + z * z) / 12.0
        return (side, side, mass_kg * r2 / 2.0)
    if shape == "ellipsoid":
        a, b, c = x / 2.0, y / 2.0, z / 2.0
        k = mass_kg / 5.0
        return (k * (b * b + c * c), k * (a * a + c * c), k * (a * a + b * b))
    raise ConfigError(f"unknown shape {shape!r} (one of {', '.join(SHAPES)})")


def load_catalogue(path: Path | str = CATALOGUE_PATH) -> dict[str, PayloadObject]:
    """Read and check a catalogue TOML file; :class:`ConfigError` naming the bad field."""
    try:
        doc = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if doc.get("schema_version") != 1:
        raise ConfigError(f"{path}: schema_version must be 1")
    out = {}
    for oid, t in doc.get("objects", {}).items():
        where = f"{path}: objects.{oid}"
        unknown = set(t) - {"description", "shape", "dimensions_m", "mass_kg", "inertia_kg_m2"}
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
        dims = _vec3(t.get("dimensions_m"), f"{where}.dimensions_m", positive=True)
        mass = t.get("mass_kg")
        if not isinstance(mass, (int, float)) or not math.isfinite(mass) or mass <= 0:
            raise ConfigError(f"{where}.mass_kg: expected a positive number")
        shape = t.get("shape", "box")
        inertia = (
            _vec3(t["inertia_kg_m2"], f"{where}.inertia_kg_m2", positive=True)
            if "inertia_kg_m2" in t else shape_inertia(shape, dims, float(mass))
        )
        out[oid] = PayloadObject(oid, shape, dims, float(mass), inertia, str(t.get("description", "")))
    return out


@functools.cache
def default_catalogue() -> dict[str, PayloadObject]:
    return load_catalogue()


def _vec3(v, where: str, positive: bool = False) -> tuple[float, float, float]:
    if (not isinstance(v, list) or len(v) != 3
            or not all(isinstance(x, (int, float)) and math.isfinite(x) and (x > 0 or not positive)
                       for x in v)):
        raise ConfigError(f"{where}: expected 3 {'positive ' if positive else ''}finite numbers")
    return (float(v[0]), float(v[1]), float(v[2]))
