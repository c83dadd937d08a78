"""Guest helper: several exo_can command lines in one process that imported exo_can ahead.

    python guest_exo_can_runner.py READY_FILE GO_FILE '[["scan", ...], {"sleep": 1.5}, ...]'

Importing exo_can takes tens of seconds in the emulated guest, so this process imports it
while the session does other things, creates READY_FILE, waits for GO_FILE, then runs each
command line through ``exo_can.main(argv)`` (what the console script and ``python -m`` run,
with sys.exit of its result) and prints one JSON line per command: argv, rc, stdout, stderr.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from exo_ros.cli import exo_can  # after the sys.path entry


def main() -> int:
    ready, go, plan = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    Path(ready).touch()
    while not os.path.exists(go):
        time.sleep(0.02)
    for step in plan:
        if isinstance(step, dict):
            time.sleep(step["sleep"])
            continue
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                rc = exo_can.main(step)
            except SystemExit as exc:  # argparse errors
                rc = exc.code if isinstance(exc.code, int) else 2
        print(json.dumps({"argv": step, "rc": rc, "stdout": out.getvalue(),
                          "stderr": err.getvalue()}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
