"""Every error class the package defines has the one root `ExoError`.

A CLI or node boundary catches `ExoError` to tell "exo_ros refused, the message says why" from a
bug; an error class outside the tree would slip past it as a traceback.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

import exo_ros
from exo_ros.errors import ExoError


def _exception_classes() -> list[type[BaseException]]:
    """Public exception classes defined (not only imported) in any exo_ros module."""
    found = []
    for info in pkgutil.walk_packages(exo_ros.__path__, "exo_ros."):
        module = importlib.import_module(info.name)
        for name, obj in vars(module).items():
            if (inspect.isclass(obj) and issubclass(obj, BaseException)
                    and obj.__module__ == module.__name__ and not name.startswith("_")):
                found.append(obj)
    return found


def _error_classes() -> list[type[BaseException]]:
    """The errors among them (an Exception: what `except Exception` catches)."""
    return [cls for cls in _exception_classes() if issubclass(cls, Exception)]


def test_what_is_not_an_error_is_a_stop_request() -> None:
    """A BaseException that is not an Exception is a stop (`StopRequested`, raised by a stop
    signal so that the `finally` blocks that exit motor mode run): a KeyboardInterrupt, which
    no `except Exception` swallows on its way out."""
    others = [cls for cls in _exception_classes() if not issubclass(cls, Exception)]
    assert others, "the walk finds the stop request"
    assert all(issubclass(cls, KeyboardInterrupt) for cls in others), others


def test_the_walk_finds_the_known_errors() -> None:
    names = {cls.__name__ for cls in _error_classes()}
    assert {"CanbusError", "MotorFault", "NoReplyError", "ConfigError", "BagError",
            "PlantDivergedError"} <= names


@pytest.mark.parametrize("cls", _error_classes(), ids=lambda c: f"{c.__module__}.{c.__name__}")
def test_every_error_class_is_an_exo_error(cls: type[BaseException]) -> None:
    assert issubclass(cls, ExoError)


def test_errors_keep_the_builtin_they_extended() -> None:
    """Generic callers that catch ValueError / RuntimeError keep working."""
    from exo_ros.canbus.errors import CodecError
    from exo_ros.recording.bag import BagError
    from exo_ros.schema import ConfigError
    from exo_ros.sim.plant import PlantDivergedError

    assert issubclass(ConfigError, ValueError) and issubclass(CodecError, ValueError)
    assert issubclass(BagError, RuntimeError) and issubclass(PlantDivergedError, RuntimeError)


def test_one_fault_name_per_meaning() -> None:
    """The driver's latched fault and the safety layer's fault flags are different types with
    different names, so an import can no longer pick the wrong one."""
    from exo_ros.canbus import driver
    from exo_ros.safety import layer

    assert hasattr(driver, "DriverFault") and not hasattr(driver, "Fault")
    assert layer.Fault is not driver.DriverFault
