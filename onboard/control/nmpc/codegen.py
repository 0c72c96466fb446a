"""Generated-code cache: Function.generate → gcc → casadi.external, keyed by a problem hash.

The shared library for a problem is built once and reused by every later start: its file name
carries a hash of the problem definition, the casadi version, the compiler and its flags. Files
are written into a private temporary directory and moved into place with ``os.replace``, so
two processes never see a half-written library (the last one to finish wins; both are equal).
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca

from onboard.errors import SolverError

log = logging.getLogger(__name__)

BASE_FLAGS = ("-shared", "-fPIC")
COMPILE_TIMEOUT_S = 900.0
PROGRESS_EVERY_S = 5.0

Progress = Callable[[str], None]


@dataclass(frozen=True)
class BuildResult:
    path: Path                  # the shared library
    key: str
    compiled: bool              # False: loaded from the cache
    functions: dict[str, ca.Function] = field(repr=False)
    stage_s: dict[str, float] = field(default_factory=dict)   # generate/compile/load seconds


def compiler() -> str:
    return os.environ.get("CC", "gcc")


@lru_cache(maxsize=None)
def compiler_version(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=10.0, check=True)
    except (OSError, subprocess.SubprocessError) as exc:
        raise SolverError(f"C compiler {cc!r} is not usable ({exc}); install gcc or set $CC") from exc
    return out.stdout.splitlines()[0] if out.stdout else cc


def cache_key(material: dict, flags: Sequence[str]) -> str:
    """A short hash of everything that determines the generated library."""
    cc = compiler()
    blob = json.dumps({"problem": material, "casadi": ca.__version__, "cc": compiler_version(cc),
                       "flags": list(BASE_FLAGS) + list(flags)}, sort_keys=True, default=list)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def library_path(cache_dir: Path, name: str, key: str) -> Path:
    return Path(cache_dir) / f"{name}_{key}.so"


def build_or_load(name: str, make_functions: Callable[[], Sequence[ca.Function]], function_names: Sequence[str],
                  material: dict, cache_dir: Path, flags: Sequence[str] = ("-O3",),
                  progress: Progress | None = None) -> BuildResult:
    """Load ``name`` from the cache, or generate and compile it first (``make_functions`` is only
    called then). Returns the loaded ``casadi.external`` Functions by name."""
    say = progress or log.info
    cache_dir = Path(cache_dir).expanduser()
    key = cache_key(material, flags)
    lib = library_path(cache_dir, name, key)
    stages: dict[str, float] = {}
    compiled = False
    if not lib.exists():
        compiled = True
        cache_dir.mkdir(parents=True, exist_ok=True)
        stages = _compile(name, make_functions(), material, cache_dir, lib, list(flags), say)
    t0 = time.perf_counter()
    try:
        functions = {fn: ca.external(fn, str(lib)) for fn in function_names}
    except RuntimeError as exc:
        raise SolverError(f"cannot load the NMPC library {lib}: {exc}; delete it to rebuild") from exc
    stages["load"] = time.perf_counter() - t0
    if compiled:
        say(f"NMPC solver: loaded {lib.name} ({stages['load']:.2f} s)")
    else:
        log.info("NMPC solver: loaded %s from the cache (%.3f s)", lib, stages["load"])
    return BuildResult(lib, key, compiled, functions, stages)


def _compile(name: str, functions: Sequence[ca.Function], material: dict, cache_dir: Path, lib: Path,
             flags: list[str], say: Progress) -> dict[str, float]:
    stages = {}
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=cache_dir))
    try:
        t0 = time.perf_counter()
        say(f"NMPC solver: not in the cache, building {lib.name} [1/3 generate C]")
        gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        for f in functions:
            gen.add(f)
        gen.generate(str(tmp) + os.sep)
        stages["generate"] = time.perf_counter() - t0
        say(f"NMPC solver: generated C in {stages['generate']:.1f} s [2/3 compile, {' '.join(flags)}]")
        t0 = time.perf_counter()
        out = tmp / lib.name
        cmd = [compiler(), *flags, *BASE_FLAGS, str(tmp / f"{name}.c"), "-o", str(out), "-lm"]
        _run_compiler(cmd, say, t0)
        stages["compile"] = time.perf_counter() - t0
        say(f"NMPC solver: compiled in {stages['compile']:.1f} s [3/3 load]")
        manifest = tmp / "manifest.json"
        manifest.write_text(json.dumps({"material": material, "flags": flags}, indent=1, default=list))
        os.replace(manifest, lib.with_suffix(".json"))
        os.replace(out, lib)           # atomic: readers see nothing or the whole library
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return stages


def _run_compiler(cmd: list[str], say: Progress, t0: float) -> None:
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        while True:
            try:
                _, err = proc.communicate(timeout=PROGRESS_EVERY_S)
                break
            except subprocess.TimeoutExpired:
                elapsed = time.perf_counter() - t0
                if elapsed > COMPILE_TIMEOUT_S:
                    raise SolverError(f"compiling the NMPC solver took more than {COMPILE_TIMEOUT_S:.0f} s") from None
                say(f"NMPC solver: compiling … {elapsed:.0f} s")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10.0)
    if proc.returncode != 0:
        raise SolverError(f"compiling the NMPC solver failed ({' '.join(cmd)}):\n{err[-2000:]}")
