"""
The only modules that import rclpy: the node, the bag player and the recorder.
"""
