"""fgloc: factor-graph localization of wheeled indoor robots, with the EKF and MCL baselines."""

from fgloc.errors import FglocError

__version__ = "0.1.0"
__all__ = ["FglocError", "__version__"]
