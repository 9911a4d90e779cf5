"""The Kinova JACO2 6-DOF arm model (j2n6s300): one DH table, from which forward kinematics, the Jacobian,
inverse kinematics and the URDF the simulator loads are all derived, so that every part shares one geometry."""
