"""
The only modules that import rclpy: the node (its parameters, its diagnostics), player, recorder.
"""
