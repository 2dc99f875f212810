"""Robot hand drivers behind one small interface (``teleop.drivers.base.HandDriver``), chosen by the
hand's YAML (``driver: {type: sim | dynamixel | modbus, ...}``) through ``open_driver``."""

from teleop.drivers.base import DriverConfigError, DriverFault, HandDriver, open_driver

__all__ = ["DriverConfigError", "DriverFault", "HandDriver", "open_driver"]
