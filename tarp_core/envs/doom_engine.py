"""The ViZDoom engine process behind one DoomEnv: started and watched so that it neither outlives its
controller nor leaves it waiting forever.

ViZDoom runs the game as a separate engine process, and the controller (`DoomGame`, in this process)
waits for the engine's every answer without a timeout, some calls holding this process's GIL while they
wait (measured: `close()`). A watchdog process of the engine's own (tarp_core.envs.doom_watchdog) ends it
- when a call into the game has waited past its limit (START_LIMIT_S for `init`, CALL_LIMIT_S for
  `new_episode` and `make_action`, CLOSE_LIMIT_S for `close`), after the stack of every thread of this
  process is printed to stderr (faulthandler, on SIGUSR2): a close that hung then returns, a step or a
  reset raises EngineHung, naming it. A start that hung ends this process: ViZDoom's controller crashes
  (SIGSEGV) when its engine dies during `init()`, however it dies (measured), so it cannot be tried
  again here; a collection worker or an env worker that dies so is reported as died, and a study resumes.
- when this process dies without closing the game (killed by a signal, a timeout, a collection worker
  terminated, even while `init()` is still starting the engine).

Around each call the controller writes (start time, limit, call) into a small clock file that the
watchdog reads once every POLL_S (two memory writes a step). The engine is found by a token in its
environment (GUARD_VARIABLE, set around `init()`, so only this env's engine has it). Each engine writes
its settings file (vizdoom.ini) into a temporary folder of its own, with the clock, removed when it
closes: not into the user's working directory, and not into one file that the engines of parallel
collection workers write at once.
"""

import faulthandler
import mmap
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from typing import Callable, Optional

from tarp_core.envs import doom_watchdog
from tarp_core.envs.doom_watchdog import CALL, CALLS, CLOCK, GUARD_VARIABLE

START_LIMIT_S = 120.0  # an engine starts in about 0.3 s on an idle machine
CALL_LIMIT_S = 120.0   # one tic of the deathmatch takes milliseconds
CLOSE_LIMIT_S = 30.0
POLL_S = 1.0
_STACKS_ON_SIGUSR2 = []  # registered once per process


class EngineHung(RuntimeError):
    """The engine stopped answering a call and was killed."""


def _stacks_on_request() -> bool:
    """Have SIGUSR2 print every thread's stack to stderr, from C: it works while a thread holds the GIL.
    False where it cannot (no SIGUSR2, the signal somebody else's, no usable stderr)."""
    if _STACKS_ON_SIGUSR2:
        return True
    if not hasattr(signal, "SIGUSR2") or signal.getsignal(signal.SIGUSR2) != signal.SIG_DFL:
        return False
    try:
        # fd 2 itself (sys.__stderr__), not whatever sys.stderr is now: that file may be closed by then
        faulthandler.register(signal.SIGUSR2, file=sys.__stderr__, all_threads=True)
    except (AttributeError, ValueError, OSError, RuntimeError):
        return False
    _STACKS_ON_SIGUSR2.append(True)
    return True


class Engine:
    """The engine of the DoomGame that `build()` configures: `start()` it, run each call through
    `call(what, fn, *args)` (fn a method of `engine.game`), `close()`."""

    def __init__(self, build: Callable):
        self._build = build
        self.game = None
        self._token = uuid.uuid4().hex
        self._folder = tempfile.mkdtemp(prefix="tarp-vizdoom-")
        clock = os.path.join(self._folder, "clock")
        with open(clock, "wb") as f:
            f.write(bytes(CLOCK.size))
        with open(clock, "r+b") as f:
            self._clock = mmap.mmap(f.fileno(), CLOCK.size)
        self._watchdog: Optional[subprocess.Popen] = None
        if os.path.isdir("/proc"):
            stacks = "1" if _stacks_on_request() else "0"
            self._watchdog = subprocess.Popen(
                [sys.executable, "-I", "-S", doom_watchdog.__file__, str(os.getpid()), self._token, clock,
                 str(POLL_S), stacks], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, start_new_session=True)

    # the calls --------------------------------------------------------------------------------------
    def start(self) -> None:
        """build().init(), watched (the engine inherits the token in its environment)."""
        self.game = self._build()
        self.game.set_doom_config_path(os.path.join(self._folder, "vizdoom.ini"))
        saved = os.environ.get(GUARD_VARIABLE)
        os.environ[GUARD_VARIABLE] = self._token
        try:
            self._watched("init", START_LIMIT_S, self.game.init)
        except BaseException:
            self._end()
            raise
        finally:
            if saved is None:
                os.environ.pop(GUARD_VARIABLE, None)
            else:
                os.environ[GUARD_VARIABLE] = saved

    def call(self, what: str, fn: Callable, *args):
        """fn(*args), watched: EngineHung when the engine stopped answering it."""
        try:
            return self._watched(what, CALL_LIMIT_S, fn, *args)
        except Exception as err:
            if self._killed():
                raise EngineHung(f"the ViZDoom engine stopped answering {what} for {CALL_LIMIT_S:.0f} s and was "
                                 "killed (the stack of every thread is printed above)") from err
            raise

    def close(self) -> None:
        """game.close(), watched: an engine that does not end within CLOSE_LIMIT_S is killed."""
        try:
            self._watched("close", CLOSE_LIMIT_S, self.game.close)
        except Exception:
            if not self._killed():
                raise
        finally:
            self._end()

    # the machinery ----------------------------------------------------------------------------------
    def _watched(self, what: str, limit: float, fn: Callable, *args):
        CALL.pack_into(self._clock, 0, time.time(), limit, CALLS[what])
        try:
            return fn(*args)
        finally:
            CALL.pack_into(self._clock, 0, 0.0, limit, CALLS[what])

    def _killed(self) -> bool:
        """Whether the watchdog killed the engine in a call (it writes the clock's fourth slot)."""
        return CLOCK.unpack_from(self._clock, 0)[3] != 0

    def _end(self) -> None:
        """End the watchdog (the engine has closed, or failed to start) and remove the folder."""
        if self._clock.closed:
            return
        if self._watchdog is not None:
            self._watchdog.kill()
            self._watchdog.wait()
        self._clock.close()
        shutil.rmtree(self._folder, ignore_errors=True)
