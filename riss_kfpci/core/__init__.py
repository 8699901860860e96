"""Navigation core: numpy/scipy only, no ROS, no I/O, no clocks."""
