"""
Data in and out (no rclpy): message conversion, bags, importers, simulator, evaluation, reports.
"""
