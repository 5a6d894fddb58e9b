"""Tools over ROS data: the field demo, the calibrator, bag reading and writing."""
