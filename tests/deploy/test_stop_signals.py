"""A process of a run stops cleanly on SIGTERM even when the signal lands while its main thread
waits on the very event the signal sets (the sim server's realtime loop, the radio's delay, the
router do): the signal handler must not take that event's lock."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WAITER = """
import sys, time
from deploy.roles import stop_event
stop = stop_event()
assert stop_event() is stop  # one per process
print("ready", flush=True)
deadline = time.monotonic() + 20
while not stop.is_set() and time.monotonic() < deadline:
    stop.wait(0.00001)  # in and out of the event's lock all the time
print("stopped" if stop.is_set() else "not stopped", flush=True)
"""


def test_sigterm_storm_stops_a_main_thread_waiting_on_the_stop_event():
    child = subprocess.Popen(
        [sys.executable, "-c", WAITER], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    try:
        assert child.stdout.readline().strip() == "ready"
        for _ in range(300):  # a launcher's SIGTERM, its fork server's forward, Ctrl-C...
            os.kill(child.pid, signal.SIGTERM)
            time.sleep(0.0005)
        out, _ = child.communicate(timeout=10)  # the handler that set the event itself hung
        # A SIGTERM of the storm that comes once the interpreter is exiting ends it (-15).
        assert out.strip() == "stopped" and child.returncode in (0, -signal.SIGTERM)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=5)
        child.stdout.close()
