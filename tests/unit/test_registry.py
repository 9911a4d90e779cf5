"""Driver lookup by name (drivers/registry.py): classes and factory functions, and clear refusals."""

import pytest

from drivers import registry
from drivers.base import ArmDriver


def test_a_registered_factory_function_makes_the_driver(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN_DRIVERS, "sim_inline_test", "drivers.sim.process:sim_driver")
    driver = registry.create_driver("sim_inline_test", process=False, clock="batch")
    assert isinstance(driver, ArmDriver) and driver.clock == "batch"


def test_what_is_not_a_driver_is_refused_by_name(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN_DRIVERS, "a_class", "collections:OrderedDict")
    with pytest.raises(TypeError, match="'a_class' .*neither an ArmDriver subclass nor a function"):
        registry.create_driver("a_class")
    monkeypatch.setitem(registry.BUILTIN_DRIVERS, "a_function", "builtins:vars")
    with pytest.raises(TypeError, match="'a_function' .*made a dict, not an ArmDriver"):
        registry.create_driver("a_function")
    with pytest.raises(ValueError, match="unknown arm driver 'teapot'; available: .*kinova.*sim"):
        registry.create_driver("teapot")
