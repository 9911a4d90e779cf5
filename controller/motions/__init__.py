"""Motions: what the control loop sends, one kind per file (as franky's motions). One motion is active at a time; a
new one replaces it (the joystick preempts a replay), and the loop sends its target through the safety filter.

Each motion answers, once per period, the joint velocity it wants (rad/s) and, where it moves the fingers, their
target (0 open .. 1 closed); it runs only in its own modes (`Motion.modes`) and ends by setting `outcome`.
"""
