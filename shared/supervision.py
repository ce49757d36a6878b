"""Children that never outlive their launcher.

A process that ``wavehil up`` starts (vehicle, ground, netem, the dashboard) is
given ``--parent-pid PID``.  Two independent lines make it stop when that parent
dies, whatever killed it (SIGKILL included, where the parent runs no code):

1. the kernel: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` (Linux) delivers SIGTERM the
   moment the parent exits, and SIGTERM is a clean stop in every process;
2. the process itself: a daemon thread polls ``getppid()``; once the parent is gone
   it asks for a clean stop, and should the process still be alive ``grace_s``
   later it ends it with ``os._exit`` (a Zenoh session that will not close must not
   keep an orphan alive at 1 kHz).

A process started by hand or in a container has no ``--parent-pid`` and is not
watched.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def set_parent_death_signal(signum: int = signal.SIGTERM) -> bool:
    """Ask the kernel to send ``signum`` to this process when its parent dies; False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_PDEATHSIG, int(signum), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class ParentWatch:
    """Stop this process when ``parent_pid`` is no longer its parent.

    ``on_gone(reason)`` is called once, from the watcher thread (it must only set a
    flag or send a signal); ``grace_s`` later the process is ended with ``exit_code``.
    """

    def __init__(
        self,
        parent_pid: int,
        on_gone: Callable[[str], None],
        poll_s: float = 0.2,
        grace_s: float = 3.0,
        exit_code: int = 129,
    ):
        self.parent_pid = int(parent_pid)
        self.on_gone = on_gone
        self.poll_s = poll_s
        self.grace_s = grace_s
        self.exit_code = exit_code
        self.kernel_signal = False
        self.gone = threading.Event()
        self._thread: threading.Thread | None = None

    def parent_alive(self) -> bool:
        return os.getppid() == self.parent_pid

    def start(self) -> ParentWatch:
        self.kernel_signal = set_parent_death_signal(signal.SIGTERM)
        self._thread = threading.Thread(target=self._watch, name="parent-watch", daemon=True)
        self._thread.start()
        return self

    def _watch(self) -> None:
        # the parent may have died before prctl took effect: the first check covers that race
        while self.parent_alive():
            time.sleep(self.poll_s)
        self.gone.set()
        self.on_gone(f"launcher (pid {self.parent_pid}) gone")
        time.sleep(self.grace_s)
        try:
            sys.stderr.write(f"[supervision] still running {self.grace_s:g} s after the launcher died: exiting\n")
            sys.stderr.flush()
        except (OSError, ValueError):  # the terminal may be gone with the launcher
            pass
        os._exit(self.exit_code)


def watch_parent(parent_pid: int | None, on_gone: Callable[[str], None], **kwargs) -> ParentWatch | None:
    """Start a :class:`ParentWatch` when ``parent_pid`` is given (``--parent-pid``), else do nothing."""
    if parent_pid is None:
        return None
    return ParentWatch(parent_pid, on_gone, **kwargs).start()


def signal_self(signum: int = signal.SIGTERM) -> Callable[[str], None]:
    """An ``on_gone`` that sends this process ``signum`` (for a program whose clean stop is a signal
    handler that may run twice, such as the dashboard's SIGTERM → exit)."""

    def on_gone(_reason: str) -> None:
        os.kill(os.getpid(), signum)

    return on_gone


def add_parent_flag(parser) -> None:
    parser.add_argument(
        "--parent-pid",
        type=int,
        default=None,
        metavar="PID",
        help="stop when process PID ends (wavehil up passes its own pid to the processes it starts)",
    )
