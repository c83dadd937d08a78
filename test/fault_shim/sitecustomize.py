"""Faults injected into a process for test_driver_exits.py and test_exo_sim.py: on PYTHONPATH,
Python imports this before the node's module, and with EXO_TEST_FAULT set it breaks one thing
the process calls.
No parameter or bus frame can make a callback, a thread or the safe stop raise (their bugs are
what the exit paths must survive), so the test provokes them here, from outside the product:

- ``command``: a /slave/joint_commands message naming the joint "raise" raises in the
  subscription callback (MotorDriver.set_command);
- ``thread``: a thread of the process raises once the file EXO_TEST_FAULT_TRIGGER exists;
- ``pose``: recording the shutdown pose raises RuntimeError (write_shutdown_pose), inside the
  safe stop, before the motors are stopped.
"""

import os
import threading
import time

_FAULT = os.environ.get("EXO_TEST_FAULT", "")

if _FAULT == "command":
    from exo_ros.canbus import driver as _driver

    _set_command = _driver.MotorDriver.set_command

    def _raising_set_command(self, joint, *args, **kwargs):
        if joint == "raise":
            raise RuntimeError("injected: a bug in the command callback")
        return _set_command(self, joint, *args, **kwargs)

    _driver.MotorDriver.set_command = _raising_set_command
elif _FAULT == "thread":
    def _worker() -> None:
        trigger = os.environ["EXO_TEST_FAULT_TRIGGER"]
        while not os.path.exists(trigger):
            time.sleep(0.05)
        raise RuntimeError("injected: a bug in a worker thread")

    threading.Thread(target=_worker, name="worker", daemon=True).start()
elif _FAULT == "pose":
    from exo_ros.canbus import homing as _homing

    def _raising_write(*args, **kwargs):
        raise RuntimeError("injected: the pose recording raised")

    _homing.write_shutdown_pose = _raising_write
