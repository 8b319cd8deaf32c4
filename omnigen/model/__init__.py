"""What the robot is: its file, geometry, float kinematics, motion model and the true robot."""
