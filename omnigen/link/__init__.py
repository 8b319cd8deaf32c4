"""The host end of the robot's serial link: the protocol table, the session, dead reckoning."""
