"""Clients of the controller service: the terminal joystick and the voice client's text path."""
