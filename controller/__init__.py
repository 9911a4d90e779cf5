"""The wmra application: the service that owns the arm, the `wmra` command line and configuration.

It is the only part that wires `learning` (pure computation) and `drivers` (hardware) together.
"""
