"""NMPC: problem definition, generated-code cache and Gauss-Newton RTI solver.

- :mod:`.config` NmpcConfig (Table II defaults, TOML loadable)
- :mod:`.problem` the symbolic OCP (built on onboard.model.dynamics)
- :mod:`.codegen` generate → gcc → casadi.external, cached by a problem hash
- :mod:`.solver` the RTI (compiled linearisation + hpipm)
- :mod:`.controller` NmpcController, the Controller contract with failure handling
- :mod:`.stage_params` StageParamProvider ("morph_aware" | "frozen")
- :mod:`.disturbance` offset-free option: disturbance observer and target correction
"""
from onboard.control.nmpc.config import NmpcConfig
from onboard.control.nmpc.reference import hover_window
from onboard.control.nmpc.stage_params import StageParamProvider

__all__ = ["NmpcConfig", "NmpcController", "StageParamProvider", "hover_window"]


def __getattr__(name):
    if name == "NmpcController":   # imports casadi and may compile: only on demand
        from onboard.control.nmpc.controller import NmpcController
        return NmpcController
    raise AttributeError(name)
