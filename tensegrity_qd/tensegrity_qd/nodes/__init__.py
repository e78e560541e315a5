"""rclpy nodes: thin shells over the ROS-free core (descriptor, planner, recorder, replay)."""
