"""Export of a gain set to the robot's software (ROS 2 parameter files)."""
