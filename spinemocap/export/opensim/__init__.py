"""OpenSim: a spine model for the tape, files (TRC, setups), inverse kinematics and intervertebral angles."""
