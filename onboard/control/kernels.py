"""Small per-step math as CasADi Functions evaluated in place: the reference-math hot path.

The onboard loop runs the reference math (flatness, allocation, the offset-free target, the
delay shift) every 10 ms on arrays of M = N+1 = 21 rows. In numpy each of the 50-150 calls of
such a function costs 1-5 µs of overhead on arrays that small; in plain Python floats each of
the ~300 operations per row costs ~30-50 ns. A CasADi SX Function runs the same operations in
its virtual machine at a few ns each, so the fast forms are written once as scalar SX code per
row, mapped over the rows, and evaluated through ``Function.buffer()`` on preallocated numpy
arrays (no numpy↔DM conversion), as the NMPC's own solver is. The readable numpy forms stay
beside them as the reference and the tests hold the two to the same numbers.

:func:`kernel` returns the evaluator of a Function for the calling thread: the Function is built
once per process (building SX from Python is slow, ~0.1 ms per operation here, so a row of
~300 operations takes ~50 ms the first time), the buffers once per thread (an evaluator is not
reentrant, two threads must not share one).

Memory layout: a numpy C-ordered (M, c) array has the memory of a column-major casadi (c, M)
matrix, so a row-per-stage array is a column-per-stage matrix without any copy or transpose.
"""
from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import casadi as ca
import numpy as np

MAX_ROWS = 64      # larger arrays take the numpy forms (a kernel's code grows with its rows)

_FUNCTIONS: dict[tuple, ca.Function] = {}
_FUNCTIONS_LOCK = threading.Lock()
_LOCAL = threading.local()
_WARM_UPS: list[Callable[[int], object]] = []     # the modules' kernel getters, for warm_up()


class Kernel:
    """One Function with its zero-copy argument and result buffers (numpy arrays)."""

    def __init__(self, fn: ca.Function, in_shapes: list[tuple[int, ...]], out_shapes: list[tuple[int, ...]]):
        self.fn = fn                          # the buffer does not keep its Function alive
        self.inputs = [np.zeros(s) for s in in_shapes]
        self.outputs = [np.zeros(s) for s in out_shapes]
        for i, arr in enumerate(self.inputs):
            if arr.size != fn.nnz_in(i):
                raise ValueError(f"{fn.name()}: input {i} has {fn.nnz_in(i)} entries, not {arr.shape}")
        for i, arr in enumerate(self.outputs):
            if arr.size != fn.nnz_out(i):
                raise ValueError(f"{fn.name()}: output {i} has {fn.nnz_out(i)} entries, not {arr.shape}")
        self._buf, self._eval = fn.buffer()
        for i, arr in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self.outputs):
            self._buf.set_res(i, memoryview(arr))

    def __call__(self, *args) -> list[np.ndarray]:
        """Copy ``args`` into the inputs (numpy broadcasting rules), evaluate, return the result
        buffers (overwritten by the next call: copy what is kept)."""
        for dst, src in zip(self.inputs, args):
            dst[...] = src
        self._eval()
        return self.outputs


def kernel(key: tuple, build: Callable[[], tuple[ca.Function, list, list]]) -> Kernel:
    """The calling thread's evaluator for ``key``; ``build()`` returns (Function, input shapes,
    output shapes) and runs once per process for a key."""
    cache = getattr(_LOCAL, "kernels", None)
    if cache is None:
        cache = _LOCAL.kernels = {}
    k = cache.get(key)
    if k is None:
        with _FUNCTIONS_LOCK:
            spec = _FUNCTIONS.get(key)
            if spec is None:
                spec = _FUNCTIONS[key] = build()
        k = cache[key] = Kernel(*spec)
    return k


def on_warm_up(getter: Callable[[int], object]) -> None:
    """Register a module's kernel getters (called with the number of rows) for :func:`warm_up`."""
    _WARM_UPS.append(getter)


def warm_up(rows: int) -> None:
    """Build every registered kernel for ``rows`` rows now: a kernel's first use costs 15-120 ms
    (building its Function), which must not fall inside a control step (the onboard loop and the
    reference builder call this when they are made; later calls cost microseconds)."""
    if 0 < rows <= MAX_ROWS:
        for getter in list(_WARM_UPS):
            getter(rows)


def built() -> set[tuple]:
    """The keys of the kernels whose Function is built in this process."""
    with _FUNCTIONS_LOCK:
        return set(_FUNCTIONS)


def over_rows(stage: ca.Function, m: int, shared: Sequence[bool] = ()) -> ca.Function:
    """``stage`` applied to each of ``m`` rows, inlined into one SX Function (straight-line code
    runs faster in the virtual machine than a ``map``). Input i is a (n_i, m) matrix, i.e. an
    (m, n_i) row-per-stage numpy array, unless ``shared[i]``: then one value for every row."""
    shared = list(shared) + [False] * (stage.n_in() - len(shared))
    ins = [ca.SX.sym(stage.name_in(i), stage.size1_in(i), 1 if shared[i] else m) for i in range(stage.n_in())]
    cols = [[x] * m if sh else ca.horzsplit(x) for x, sh in zip(ins, shared)]
    per_row = [stage.call([c[k] for c in cols]) for k in range(m)]
    outs = [ca.horzcat(*(row[o] for row in per_row)) for o in range(stage.n_out())]
    return ca.Function(f"{stage.name()}_x{m}", ins, outs, stage.name_in(), stage.name_out())


def clip(x, lo, hi):
    """np.clip for SX scalars: NaN stays NaN (fmin/fmax would drop it)."""
    return ca.if_else(x < lo, lo, ca.if_else(x > hi, hi, x))
