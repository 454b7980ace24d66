"""Acquisition: drive a turntable laser scanner (board over pyserial, camera over OpenCV)."""

from lasersurf.acquisition.errors import AcquisitionError

__all__ = ["AcquisitionError"]
