"""Simulated servo board: mechanics, the firmware under simavr, the firmware core as a library."""
from sim.servo_board.board import (
    ServoBoardSim,
    ServoCoreSim,
    SharedLibServoBoard,
    SimavrServoBoard,
    open_board,
)
from sim.servo_board.mechanics import MechanicsParams, ServoMechanics
from sim.servo_board.wire import SerialFaultConfig, load_serial_faults, serial_faults_from_mapping

__all__ = ["MechanicsParams", "SerialFaultConfig", "ServoBoardSim", "ServoCoreSim", "ServoMechanics",
           "SharedLibServoBoard", "SimavrServoBoard", "load_serial_faults", "open_board",
           "serial_faults_from_mapping"]
