"""Readers for recorded logs (CARMEN laser logs for ``usv-console slam``: :mod:`.carmen`)."""

from console.logs.carmen import CarmenError, CarmenLog, LaserScan, flaser_angles, read_carmen

__all__ = ["CarmenError", "CarmenLog", "LaserScan", "flaser_angles", "read_carmen"]
