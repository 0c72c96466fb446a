"""Simulated servo board: mechanics, the firmware under simavr, the firmware core as a library."""
from sim.servo_board.board import (
    ServoBoardSim,
    ServoCoreSim,
    SharedLibServoBoard,
    SimavrServoBoard,
    open_board,
)
from sim.servo_board.mechanics import MechanicsParams, ServoMechanics

__all__ = ["MechanicsParams", "ServoBoardSim", "ServoCoreSim", "ServoMechanics",
           "SharedLibServoBoard", "SimavrServoBoard", "open_board"]
