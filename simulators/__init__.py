"""Simulators: stand-ins for the scanner hardware (mock board firmware, synthetic camera).

Importing this package registers the ``sim://`` serial URL handler with pyserial, so
``serial.serial_for_url("sim://horus?clock=virtual")`` returns a port onto a mock board.
"""

import serial

from lasersurf.simulators.errors import SimulatorError

if "lasersurf.simulators.serial_handlers" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("lasersurf.simulators.serial_handlers")

__all__ = ["SimulatorError"]
