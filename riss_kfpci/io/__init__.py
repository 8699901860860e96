"""Data in and out (no rclpy): messages, bags, importers, simulator, evaluation, reports."""
