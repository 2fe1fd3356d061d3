"""covio: online continual learning for visual-inertial odometry (CoVIO)."""

__version__ = "0.1.0"
