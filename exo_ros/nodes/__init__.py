"""rclpy nodes: thin shells around the core (the only modules, with cli/, that import ROS)."""
