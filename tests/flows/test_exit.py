"""The command line's exit without the interpreter's teardown: what a normal exit does first still happens."""

from __future__ import annotations

import subprocess
import sys

from tests.flows.conftest import ROOT

_CHILD = r'''
import atexit, concurrent.futures, sys, threading, time
from pathlib import Path
out = Path(sys.argv[1])
pool = concurrent.futures.ThreadPoolExecutor(2)  # idle and never shut down: a normal exit stops it
pool.submit(lambda: 1).result()
def late():  # a non-daemon thread still working when the command returns: waited for
    time.sleep(0.3)
    out.with_suffix(".thread").write_text("done")
threading.Thread(target=late).start()
atexit.register(lambda: out.with_suffix(".atexit").write_text("ran"))
from flows.runtime import exit_without_teardown
print("printed before the exit", end="")  # no newline: flushed by the exit, not by a line end
exit_without_teardown(7)
'''


def test_the_exit_waits_for_threads_runs_exit_handlers_flushes_and_keeps_the_status(tmp_path):
    marker = tmp_path / "marker"
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(marker)], cwd=ROOT, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 7, proc.stderr[-2000:]
    assert proc.stdout == "printed before the exit"
    assert marker.with_suffix(".thread").read_text() == "done"
    assert marker.with_suffix(".atexit").read_text() == "ran"
