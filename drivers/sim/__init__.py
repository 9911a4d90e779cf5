"""The pybullet simulated JACO: the driver, its world (table, bottle, cup, mouth) and grasping."""
