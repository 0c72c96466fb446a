"""Hand-rolled Gauss-Newton real-time iteration: compiled linearisation + casadi's hpipm conic.

Per call: ``rti_prep`` (generated C) shifts the previous solution by one control period and
returns the QP in Δw; hpipm solves it; w = w_lin + Δw. The two halves can run apart, as in
acados' RTI phases: :meth:`RtiSolver.prepare` before the state arrives (the measured state enters
the QP only through stage 0's bounds), :meth:`RtiSolver.feedback` when it does. Both Functions are evaluated through
casadi's zero-copy ``Function.buffer()`` on preallocated numpy arrays, so the hot path does no
numpy↔DM conversion at all.
"""
from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import casadi as ca
import numpy as np

from onboard.control.nmpc.codegen import BuildResult, Progress, build_or_load
from onboard.control.nmpc.problem import NmpcProblem

LIB_NAME = "ringrotor_nmpc"
log = logging.getLogger(__name__)


def build_rti(problem: NmpcProblem, cache_dir: str | Path | None = None,
              progress: Progress | None = None) -> BuildResult:
    """The compiled ``rti_prep`` of this problem, from the cache or freshly built."""
    cfg = problem.config
    return build_or_load(LIB_NAME, lambda: [problem.rti_function()], ["rti_prep"], problem.key_material(),
                         Path(cache_dir) if cache_dir is not None else cfg.cache_path, cfg.opt_flags, progress)


class RtiSolver:
    """Holds the buffers of one RTI. Fill :attr:`params` and :attr:`w_prev`, call :meth:`solve`."""

    def __init__(self, problem: NmpcProblem, prep: ca.Function):
        cfg = problem.config
        self.problem = problem
        self.params = np.zeros(problem.n_p)
        self.w_prev = np.zeros(problem.nw)
        self.w = np.zeros(problem.nw)
        self._prep_out = [np.zeros(prep.nnz_out(i)) for i in range(prep.n_out())]
        self.w_lin = self._prep_out[0]
        self._prep_buf, self._prep_eval = prep.buffer()
        self._prep_buf.set_arg(0, memoryview(self.w_prev))
        self._prep_buf.set_arg(1, memoryview(self.params))
        for i, arr in enumerate(self._prep_out):
            self._prep_buf.set_res(i, memoryview(arr))

        opts = dict(problem.hpipm_structure)
        opts.update({"hpipm": {"mode": cfg.qp_mode, "iter_max": cfg.qp_iter_max},
                     "print_time": False, "error_on_fail": False})
        self._qp = ca.conic("nmpc_qp", "hpipm", {"h": prep.sparsity_out("H"), "a": prep.sparsity_out("A")}, opts)
        _, h, g, a, b, lbx, ubx = self._prep_out
        qp_in = {"h": h, "g": g, "a": a, "lba": b, "uba": b, "lbx": lbx, "ubx": ubx}
        self._qp_in = [qp_in.get(name, np.zeros(self._qp.nnz_in(i))) for i, name in enumerate(self._qp.name_in())]
        self._qp_out = [np.zeros(self._qp.nnz_out(i)) for i in range(self._qp.n_out())]
        self.dw = self._qp_out[0]
        self._qp_views_in = [memoryview(a) for a in self._qp_in]   # every argument bound: hpipm reads all
        self._qp_views_out = [memoryview(a) for a in self._qp_out]
        self.qp_iterations = 0
        self.solve_s = 0.0       # prepare_s + feedback_s of the last solve
        self.prepare_s = 0.0
        self.feedback_s = 0.0
        self._qp_call = None     # the QP's buffer, made in prepare() (off the state → command path)

    def _qp_buffer(self):
        """A fresh buffer per solve (~15 µs): casadi 3.8.2's hpipm conic evaluated twice through
        the same FunctionBuffer reuses data of its first call and returns wrong steps."""
        buf, evaluate = self._qp.buffer()
        for i, view in enumerate(self._qp_views_in):
            buf.set_arg(i, view)
        for i, view in enumerate(self._qp_views_out):
            buf.set_res(i, view)
        return buf, evaluate

    def solve(self) -> bool:
        """One RTI from :attr:`w_prev` with :attr:`params`. True if the QP converged and w is finite."""
        self.prepare()
        return self.feedback(None)

    def prepare(self) -> None:
        """The preparation phase: linearise at the shifted previous solution and build the QP
        (``rti_prep``). It needs everything in :attr:`params` except the measured state x0,
        which enters the QP only through the bounds of stage 0 (see :meth:`feedback`)."""
        t0 = time.perf_counter()
        self._prep_eval()
        self._qp_call = self._qp_buffer()
        self.prepare_s = time.perf_counter() - t0

    def feedback(self, x0: np.ndarray | None) -> bool:
        """The feedback phase: put the measured state ``x0`` into the prepared QP (None: the x0
        already in :attr:`params` when :meth:`prepare` ran) and solve it. True if the QP
        converged and w is finite."""
        t0 = time.perf_counter()
        if x0 is not None:
            nx = x0.shape[0]
            self.params[:nx] = x0
            lbx, ubx = self._prep_out[5], self._prep_out[6]
            np.subtract(x0, self.w_lin[:nx], out=lbx[:nx])
            ubx[:nx] = lbx[:nx]
        qp_buf, qp_eval = self._qp_call if self._qp_call is not None else self._qp_buffer()
        self._qp_call = None                 # one solve per buffer (see _qp_buffer)
        try:
            qp_eval()
        except RuntimeError as exc:          # casadi rejects ill-posed data (NaN bounds) up front
            self.feedback_s = time.perf_counter() - t0
            self.solve_s = self.prepare_s + self.feedback_s
            self.qp_iterations = 0
            log.debug("QP rejected: %s", exc)
            return False
        np.add(self.w_lin, self.dw, out=self.w)
        self.feedback_s = time.perf_counter() - t0
        self.solve_s = self.prepare_s + self.feedback_s
        stats = qp_buf.stats()
        self.qp_iterations = stats.get("iter_count", 0)
        return bool(stats.get("success", False)) and math.isfinite(float(self.w.sum()))
