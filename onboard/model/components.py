"""Rigid parts of the vehicle and their inertia (eq. 3-4 of the paper).

Every inertia is about the part's own centre of mass, in body FLU axes, in kg·m².
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.frames import rot_z  # noqa: F401 - re-exported for onboard.model.vehicle


def skew(r: np.ndarray) -> np.ndarray:
    """[r]x, so that skew(a) @ b == cross(a, b)."""
    x, y, z = r
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def parallel_axis(inertia_cog: np.ndarray, mass_kg: float, offset_m: np.ndarray) -> np.ndarray:
    """Inertia about a point displaced by -offset from the COG: J - m [r]x^2 (eq. 6 terms)."""
    s = skew(np.asarray(offset_m, dtype=float))
    return inertia_cog - mass_kg * (s @ s)


def cuboid_inertia(mass_kg: float, dims_m) -> np.ndarray:
    """Solid cuboid with edges (lx, ly, lz) along the body axes."""
    lx, ly, lz = dims_m
    return mass_kg / 12.0 * np.diag([ly**2 + lz**2, lx**2 + lz**2, lx**2 + ly**2])


def cylinder_inertia(mass_kg: float, radius_m: float, height_m: float) -> np.ndarray:
    """Solid cylinder with its axis along body z (eq. 3, motors)."""
    a = (3 * radius_m**2 + height_m**2) / 12.0
    return mass_kg * np.diag([a, a, radius_m**2 / 2.0])


@dataclass(frozen=True)
class PlacedPart:
    """A part at a given size: mass, COG position (body FLU, m) and inertia about its COG."""

    name: str
    mass_kg: float
    pos_m: np.ndarray
    inertia_kg_m2: np.ndarray


def l_module_inertia(mass_kg: float, side_m: float, rim_m: float, thickness_m: float):
    """One L-shaped corner module of the front-left corner, in a frame at its outer corner.

    The module is the completed square cuboid (side x side x thickness) minus the inner
    cut-out ((side-rim) squared), as in eq. 4. Returns (COG offset from the outer corner,
    inertia about the module COG). The outer corner is at +x,+y; the module extends toward -x,-y.
    """
    area_full = side_m**2
    cut = side_m - rim_m
    area_cut = cut**2
    density = mass_kg / (thickness_m * (area_full - area_cut))  # kg/m^3
    m_full = density * thickness_m * area_full
    m_cut = density * thickness_m * area_cut
    c_full = np.array([-side_m / 2, -side_m / 2, 0.0])
    c_cut = np.array([-rim_m - cut / 2, -rim_m - cut / 2, 0.0])
    cog = (m_full * c_full - m_cut * c_cut) / mass_kg
    j_full = parallel_axis(cuboid_inertia(m_full, (side_m, side_m, thickness_m)), m_full, c_full - cog)
    j_cut = parallel_axis(cuboid_inertia(m_cut, (cut, cut, thickness_m)), m_cut, c_cut - cog)
    return cog, j_full - j_cut
