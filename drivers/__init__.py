"""Everything about the arm hardware: the JACO model, the driver interface and its backends. Nothing about tasks."""
