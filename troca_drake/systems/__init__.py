"""The world and the robot hardware: what V-REP and ROS gave the paper."""
