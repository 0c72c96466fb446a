"""Install roles: which extra of the package each console script needs.

One package holds the code of every role; the dependencies come with the extra of the role a
machine plays (pyproject.toml is the one source: this module reads the installed metadata):
``onboard`` (the Jetson), ``gs`` (the operator's laptop), ``sim`` (the HIL bench) and ``test``.
A command whose role is not installed exits 2 with one line naming the extra to install.
"""
from __future__ import annotations

import importlib.metadata as md
import re

from onboard.errors import RingRotorError

DISTRIBUTION = "ringrotor"
_NAME = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?")
_EXTRA = re.compile(r"""extra\s*==\s*["']([^"']+)["']""")


class RoleNotInstalled(RingRotorError):
    """The dependencies of a role (an extra of the package) are not installed."""


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def role_requirements(extra: str, _seen: frozenset[str] = frozenset()) -> list[str]:
    """Distribution names an extra needs (following ``ringrotor[a,b]`` self-references) plus
    the base dependencies; [] when the package metadata is not installed (a source tree)."""
    try:
        reqs = md.requires(DISTRIBUTION) or []
    except md.PackageNotFoundError:
        return []
    names: list[str] = []
    for req in reqs:
        spec, _, marker = req.partition(";")
        m_extra = _EXTRA.search(marker)
        if m_extra and m_extra.group(1) != extra:
            continue
        m = _NAME.match(spec)
        if m is None:
            continue
        name = m.group(1)
        if _normal(name) == DISTRIBUTION:
            for sub in (m.group(2) or "").split(","):
                sub = sub.strip()
                if sub and sub not in _seen:
                    names += role_requirements(sub, _seen | {extra})
        elif marker.strip() and not m_extra:
            if _marker_applies(marker):
                names.append(name)
        else:
            names.append(name)
    return sorted(set(names), key=str.lower)


def _marker_applies(marker: str) -> bool:
    """Markers other than ``extra`` (python_version, sys_platform): without the ``packaging``
    library at hand, only rule out what certainly does not apply to this interpreter."""
    import sys

    text = marker.replace(" ", "")
    if "sys_platform=='win32'" in text and sys.platform != "win32":
        return False
    if "sys_platform=='darwin'" in text and sys.platform != "darwin":
        return False
    return True


def missing(extra: str) -> list[str]:
    out = []
    for name in role_requirements(extra):
        try:
            md.distribution(name)
        except md.PackageNotFoundError:
            out.append(name)
    return out


def require(extra: str, prog: str) -> None:
    """Raise :class:`RoleNotInstalled` (one line) when ``extra``'s dependencies are missing."""
    absent = missing(extra)
    if absent:
        raise RoleNotInstalled(
            f"this command needs the '{extra}' role, which is not installed here (missing: {', '.join(absent)}); "
            f"install it from the checkout: pip install '.[{extra}]' (or the lock file's '{extra}' set)")
