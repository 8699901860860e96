"""
Data in and out: bags, dataset importers, simulator, metrics and reports (no rclpy).
"""
