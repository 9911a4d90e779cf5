"""Driver lookup by name, with plug-ins through the `wmra.drivers` entry-point group (as python-can's
`can.interface` group). A third party's package declares, in its pyproject.toml:

    [project.entry-points."wmra.drivers"]
    myarm = "myarm_wmra.driver:MyArmDriver"

and `wmra serve --driver myarm` finds it. wmra registers its own `sim` and `kinova` drivers the same way; the
table below is the fallback for running from a source tree that was never installed.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any

from drivers.base import ArmDriver

ENTRY_POINT_GROUP = "wmra.drivers"
BUILTIN_DRIVERS = {
    "sim": "drivers.sim.driver:SimDriver",
    "kinova": "drivers.kinova.driver:KinovaDriver",
}


def available_drivers() -> dict[str, str]:
    """Driver name -> "module:Class", built-ins first, then installed plug-ins."""
    found = dict(BUILTIN_DRIVERS)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found[ep.name] = ep.value
    return found


def driver_class(name: str) -> type[ArmDriver]:
    table = available_drivers()
    if name not in table:
        raise ValueError(f"unknown arm driver {name!r}; available: {', '.join(sorted(table))}")
    module_name, _, class_name = table[name].partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    if not (isinstance(cls, type) and issubclass(cls, ArmDriver)):
        raise TypeError(f"driver {name!r} ({table[name]}) is not an ArmDriver subclass")
    return cls


def create_driver(name: str, **options: Any) -> ArmDriver:
    """Instantiate the driver registered as `name` with its options (from the config's driver table)."""
    return driver_class(name)(**options)
