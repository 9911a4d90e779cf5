"""Learning from demonstration: segmentation, motion primitives, libraries and planning.

Pure computation on arrays and files. It imports neither `controller` nor `drivers`: where it needs the arm it
states what it needs as a small protocol and the caller passes an object that satisfies it.
"""
