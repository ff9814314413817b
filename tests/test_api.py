"""Parameters, the component base class and the registry."""
import types

import pluggy
import pytest

from shiftbench import Parameter, ParameterError, Shifter, ShiftResult, hookimpl
from shiftbench.registry import Registry, UnknownPlugin
from shiftbench import hookspecs


def test_parameter_conversion_and_checks():
    assert Parameter(1.0).convert("a", "2.5") == 2.5
    assert Parameter(1).convert("a", "3") == 3
    assert Parameter(True).convert("a", "off") is False
    assert Parameter("x", choices=("x", "y")).convert("a", "y") == "y"
    with pytest.raises(ParameterError, match="expects float"):
        Parameter(1.0).convert("a", "abc")
    with pytest.raises(ParameterError, match="expects int"):
        Parameter(1).convert("a", 2.5)
    with pytest.raises(ParameterError, match="one of x, y"):
        Parameter("x", choices=("x", "y")).convert("a", "z")
    with pytest.raises(ParameterError, match="> 0"):
        Parameter(1.0, low=0.0, low_open=True).convert("dx", "0")
    with pytest.raises(ParameterError, match="expects float"):
        Parameter(1.0).convert("a", "nan")


class Demo(Shifter):
    name = "demo"
    parameters = {"R": Parameter(0.2, "-", "a coefficient", low=0.0)}


def test_component_parameters():
    assert Demo().R == 0.2 and Demo(R="0.5").params == {"R": 0.5}
    assert Demo().given == frozenset() and Demo(R=0.2).given == {"R"}  # explicit, even if default
    with pytest.raises(ParameterError, match="demo has no parameter 'S' \\(known: R\\)"):
        Demo(S=1)
    with pytest.raises(ParameterError, match="demo.R"):
        Demo(R=-1)


def test_base_shifter_means_no_shift():
    res = Shifter().shift(None, None)
    assert isinstance(res, ShiftResult) and res.displacement is None and res.iterations == 0


def test_parameter_name_may_not_shadow_a_method():
    with pytest.raises(TypeError, match="shift"):
        type("Bad", (Shifter,), {"name": "bad", "parameters": {"shift": Parameter(1.0)}})


def _registry(*plugins):
    pm = pluggy.PluginManager("shiftbench")
    pm.add_hookspecs(hookspecs)
    for plugin in plugins:
        pm.register(plugin)
    return Registry(pm)


def _plugin(*classes):
    mod = types.SimpleNamespace()

    @hookimpl
    def shiftbench_register_shifters():
        return list(classes)

    mod.shiftbench_register_shifters = shiftbench_register_shifters
    return mod


def test_registry_lookup_and_unknown_name():
    reg = _registry(_plugin(Demo))
    assert reg.get("shifters", "demo") is Demo
    with pytest.raises(UnknownPlugin, match=r"unknown shifter 'nope' \(known: demo\)"):
        reg.get("shifters", "nope")


def test_registry_lists_duplicates_and_non_classes_as_unavailable():
    reg = _registry(_plugin(Demo), _plugin(Demo))
    assert reg.names("shifters") == ["demo"]
    assert "already registered" in reg.unavailable[0].reason
    reg = _registry(_plugin(object))
    assert reg.names("shifters") == [] and "not a named Shifter" in reg.unavailable[0].reason


def test_builtins_come_through_the_entry_point_group(registry):
    assert registry.names("shifters")[:1] and "no_shifting" in registry.names("shifters")
    assert "oscillating_droplet" in registry.names("cases")
    assert "wcsph" in registry.names("solvers")
    builtins = [registry.entries["shifters"]["no_shifting"], registry.entries["solvers"]["wcsph"],
                registry.entries["cases"]["oscillating_droplet"]]
    assert all(e.origin == "built-in" for e in builtins)
