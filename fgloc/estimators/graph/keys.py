"""Graph keys, only through gtsam.symbol_shorthand: X pose, V velocity, B IMU bias."""

from gtsam.symbol_shorthand import B, V, X

__all__ = ["B", "V", "X"]
