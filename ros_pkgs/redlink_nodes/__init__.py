"""redlink_nodes: the thin rclpy layer around the pure :mod:`redlink` core.

Importing this package imports no ROS module, so tools such as
``python -m redlink_nodes.ament_index`` run before rclpy is usable. Nodes live in
their own modules (``redlink_nodes.recorder``, ...); the list of ``ros2 run redlink``
executables is :data:`redlink_nodes.ament_index.EXECUTABLES`; the process environment
every launcher and test uses comes from :func:`redlink_nodes.ros_env.ros_environment`.
"""

__all__ = ["ament_index", "ros_env"]
