"""The watchdog process of one ViZDoom engine, started by tarp_core.envs.doom_engine (stdlib only: it runs
as a script, `python -I -S doom_watchdog.py PARENT TOKEN CLOCK POLL_S STACKS`, without tarp or torch).

It must live outside the controlling process: a call into ViZDoom that waits on a hung engine can hold
that process's GIL (measured: `DoomGame.close()` does), and then no thread of it runs, not even a test
runner's timeout. Every POLL_S seconds it reads CLOCK, three doubles the controller writes around each
call into the game: (the wall-clock time the call started, 0 between calls; its limit in seconds; the
call's code, CALLS), and ends the processes whose environment holds GUARD_VARIABLE=TOKEN (`kill -9`: the
engine, or whatever its start left running; a reused pid is left alone):
- when a call has waited past its limit: it says so on stderr, asks the controller for the stack of its
  every thread (with STACKS 1: SIGUSR2, which faulthandler answers without the GIL), writes the call's code into the
  clock's fourth slot (so the controller knows why the engine died) and kills the engine, which makes
  the waiting call raise. Where it finds no engine, it kills instead the child processes that the
  controller started since the call began (a fork that never became the engine), listing each with its
  state and what it waits in: the evidence of a start that never got its engine going. A start cannot
  raise: ViZDoom's controller crashes when its engine dies during `init()` (measured), and one still
  waiting START_GRACE_S later has its process killed here, saying so, rather than left waiting forever;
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
START_GRACE_S = 10.0                # a start still waiting this long after its engine was killed ends its process


def say(text: str) -> None:
    print(f"tarp: {text}", file=sys.stderr, flush=True)


def kill_engines(token: str) -> int:
    """SIGKILL every process whose environment holds GUARD_VARIABLE=token (only what ViZDoom started during
    this env's `init()` has it); how many there were."""
    needle, killed = f"{GUARD_VARIABLE}={token}".encode(), 0
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/environ", "rb") as f:
                if needle not in f.read().split(b"\0") or int(entry) == os.getpid():
                    continue
            os.kill(int(entry), signal.SIGKILL)
            killed += 1
        except OSError:
            continue
    return killed


def children_since(parent: int, since: float) -> list:
    """(pid, description) of the controller's child processes started at or after the wall-clock time `since`
    (those of a call that began then): pid, state, the kernel function it waits in, command."""
    with open("/proc/stat") as f:
        booted = next(float(line.split()[1]) for line in f if line.startswith("btime "))
    ticks, found = os.sysconf("SC_CLK_TCK"), []
    for entry in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
            fields = stat[stat.rindex(")") + 2:].split()  # fields[0] is the stat's third field, the state
            if int(fields[1]) != parent or int(entry) == os.getpid() or booted + int(fields[19]) / ticks < since - 1:
                continue
            with open(f"/proc/{entry}/wchan") as f:
                wchan = f.read().strip() or "-"
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                command = f.read().replace(b"\0", b" ").decode(errors="replace").strip()[:160]
            found.append((int(entry), f"  {entry} {fields[0]} {wchan} {command}"))
        except (OSError, ValueError, IndexError):
            continue
    return found


def end_hung_start(parent: int, clock: str, started: float) -> None:
    """Kill the controller when its `init()` (the call that began at `started`) has not ended START_GRACE_S
    after its engine was killed: ViZDoom cannot start a game again in that process."""
    deadline = time.time() + START_GRACE_S
    while time.time() < deadline:
        time.sleep(0.2)
        try:
            if os.getppid() != parent or read(clock)[0] != started:
                return  # the controller crashed (as it does when its engine dies in init) or the call ended
        except (OSError, struct.error):
            return
    say(f"ViZDoom's init() is still waiting {START_GRACE_S:.0f} s after its engine was stopped, and a game cannot "
        f"be started again in this process; ending process {parent} (a collection or env worker so ended is "
        "reported as died, and a study resumes it)")
    try:
        os.kill(parent, signal.SIGKILL)
    except OSError:
        pass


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
            say(f"the ViZDoom engine has not answered {NAMES.get(int(code), 'a call')} for {limit:.0f} s; killing it.")
            if stacks:  # the controller registered faulthandler on SIGUSR2 (doom_engine) before it started this
                try:
                    os.kill(parent, signal.SIGUSR2)
                    time.sleep(0.5)
                except OSError:
                    pass
            mark_killed(clock, code)
            if not kill_engines(token):  # no engine: kill what the call started instead (a fork that never ran it)
                late = children_since(parent, started)
                say(f"no engine of this env is running (it never started, or ended unnoticed); the child processes "
                    f"that process {parent} started since the call began, killed:\n"
                    + ("\n".join(line for _, line in late) or "  (none)"))
                for pid, _ in late:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except OSError:
                        pass
            if int(code) == CALLS["init"]:
                end_hung_start(parent, clock, started)


if __name__ == "__main__":
    watch(int(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5] == "1")
