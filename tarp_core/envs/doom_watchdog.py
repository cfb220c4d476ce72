"""The watchdog process of one ViZDoom engine, started by tarp_core.envs.doom_engine (stdlib only: it runs
as a script, `python -I -S doom_watchdog.py PARENT TOKEN CLOCK POLL_S STACKS`, without tarp or torch).

It must live outside the controlling process: a call into ViZDoom that waits on a hung engine can hold
that process's GIL (measured: `DoomGame.close()` does), and then no thread of it runs, not even a test
runner's timeout. Every POLL_S seconds it reads CLOCK, three doubles the controller writes around each
call into the game: (the wall-clock time the call started, 0 between calls; its limit in seconds; the
call's code, CALLS), and ends the engines whose environment holds
GUARD_VARIABLE=TOKEN (`kill -9`; a reused pid is left alone):
- when a call has waited past its limit: it says so on stderr, asks the controller for the stack of its
  every thread (with STACKS 1: SIGUSR2, which faulthandler answers without the GIL), writes the call's code into the
  clock's fourth slot (so the controller knows why the engine died) and kills the engine, which makes
  the waiting call raise;
- when it has been re-parented (the controller died without closing the game, even while `init()` was
  still starting the engine); it then removes the engine's folder (the clock's) and ends. The controller
  ends it once the env has closed.
"""

import os
import shutil
import signal
import struct
import sys
import time

GUARD_VARIABLE = "TARP_DOOM_GUARD"  # in each engine's environment: the token its watchdog looks for
CLOCK = struct.Struct("dddd")       # started, limit, call code, killed-in call code
CALL = struct.Struct("ddd")         # its first three slots, the controller's: (started, limit, call code)
CALLS = {"init": 1, "new_episode": 2, "make_action": 3, "close": 4}
NAMES = {code: name for name, code in CALLS.items()}


def kill_engines(token: str) -> int:
    """SIGKILL every ViZDoom engine whose environment holds GUARD_VARIABLE=token; how many there were."""
    needle, killed = f"{GUARD_VARIABLE}={token}".encode(), 0
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                if needle not in f.read().split(b"\0"):
                    continue
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                if b"viz_instance_id" not in f.read():
                    continue
            os.kill(int(entry), signal.SIGKILL)
            killed += 1
        except OSError:
            continue
    return killed


def read(path: str):
    with open(path, "rb") as f:
        return CLOCK.unpack(f.read(CLOCK.size))


def mark_killed(path: str, code: float) -> None:
    with open(path, "r+b") as f:
        f.seek(3 * 8)
        f.write(struct.pack("d", code))


def watch(parent: int, token: str, clock: str, poll_s: float, stacks: bool) -> None:
    handled = None  # the start time of the call whose engine this watchdog killed
    while True:
        time.sleep(poll_s)
        if os.getppid() != parent:  # the controller is gone: so are its engine and its folder
            kill_engines(token)
            shutil.rmtree(os.path.dirname(clock), ignore_errors=True)
            return
        try:
            started, limit, code, _ = read(clock)
        except (OSError, struct.error):
            kill_engines(token)  # the clock's folder was removed: the env is gone
            return
        if started and started != handled and time.time() - started > limit:
            handled = started
            print(f"tarp: the ViZDoom engine has not answered {NAMES.get(int(code), 'a call')} for {limit:.0f} s; "
                  "killing it.", file=sys.stderr, flush=True)
            if stacks:  # the controller registered faulthandler on SIGUSR2 (doom_engine) before it started this
                try:
                    os.kill(parent, signal.SIGUSR2)
                    time.sleep(0.5)
                except OSError:
                    pass
            mark_killed(clock, code)
            kill_engines(token)


if __name__ == "__main__":
    watch(int(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5] == "1")
