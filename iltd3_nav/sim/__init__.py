"""Built-in 2D simulator (ROS-free): worlds, lidar, vectorised environments, expert and DWA baseline."""

from iltd3_nav.sim.robot import ActionLimits

__all__ = ["ActionLimits"]
