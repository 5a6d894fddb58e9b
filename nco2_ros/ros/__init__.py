"""The ROS 2 layer: messages in, problem data out; results in, messages out."""
