"""Driver lookup by name, with plug-ins through the `wmra.drivers` entry-point group (as python-can's
`can.interface` group). A third party's package declares, in its pyproject.toml:

    [project.entry-points."wmra.drivers"]
    myarm = "myarm_wmra.driver:MyArmDriver"

and `wmra serve --driver myarm` finds it. The object named is an `ArmDriver` subclass, or a function that takes
the driver's options and returns an `ArmDriver` (as `sim` does, to choose where the simulator runs). wmra
registers its own `sim` and `kinova` drivers the same way; the table below is the fallback for running from a
source tree that was never installed.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from collections.abc import Callable
from typing import Any

from drivers.base import ArmDriver

ENTRY_POINT_GROUP = "wmra.drivers"
BUILTIN_DRIVERS = {
    "sim": "drivers.sim.process:sim_driver",
    "kinova": "drivers.kinova.driver:kinova_driver",
}


def available_drivers() -> dict[str, str]:
    """Driver name -> "module:Class", built-ins first, then installed plug-ins."""
    found = dict(BUILTIN_DRIVERS)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        found[ep.name] = ep.value
    return found


def driver_factory(name: str) -> Callable[..., ArmDriver]:
    """The class (or factory function) registered as `name`."""
    table = available_drivers()
    if name not in table:
        raise ValueError(f"unknown arm driver {name!r}; available: {', '.join(sorted(table))}")
    module_name, _, attr = table[name].partition(":")
    factory = getattr(importlib.import_module(module_name), attr)
    if (isinstance(factory, type) and not issubclass(factory, ArmDriver)) or not callable(factory):
        raise TypeError(f"driver {name!r} ({table[name]}) is neither an ArmDriver subclass nor a function")
    return factory


def create_driver(name: str, **options: Any) -> ArmDriver:
    """Instantiate the driver registered as `name` with its options (from the config's driver table)."""
    driver = driver_factory(name)(**options)
    if not isinstance(driver, ArmDriver):
        raise TypeError(f"driver {name!r} ({available_drivers()[name]}) made a {type(driver).__name__}, "
                        f"not an ArmDriver")
    return driver
