"""iltd3_nav: mapless lidar navigation with an IL-TD3 policy (ROS-free core; ROS adapters in ``nodes``)."""

__version__ = "0.1.0"
