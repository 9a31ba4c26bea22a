"""Robot integration: the `cffgn` command, ROS 2 bags and the ROS 2 node, on the service's pipeline."""
