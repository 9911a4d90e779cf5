"""The Kinova JACO host protocol driver: the 64-byte packet codec, its transports (USB, a CAN-FD bridge), the
`KinovaDriver` and an emulated arm for development and tests.

Kinova's own units (degrees, finger counts, the half-value velocity report) live only inside this package; what
leaves it is SI, as `drivers.base` requires.
"""
