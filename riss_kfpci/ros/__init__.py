"""The only modules that import rclpy: the node (parameters, diagnostics), player, recorder."""
