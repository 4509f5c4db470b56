"""SIGINT / SIGTERM handlers for long loops (PPO training, distillation): the loop finishes its
iteration, saves and returns instead of dying with unsaved work."""

from __future__ import annotations

import signal
import threading


def install_stop_handlers(handler) -> dict | None:
    """Route SIGINT and SIGTERM to `handler(signum, frame)`; returns the previous handlers (None when
    not in the main thread, where Python cannot set handlers)."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except (ValueError, OSError):  # not settable here (e.g. an embedding interpreter)
            continue
    return previous


def restore_handlers(previous: dict | None) -> None:
    for sig, handler in (previous or {}).items():
        signal.signal(sig, signal.SIG_DFL if handler is None else handler)


def announce_stop(command: str, signum: int, iteration: int, extra: str = "") -> str:
    """Print (to stderr) and return the name of the signal that asked `command` to stop after `iteration`."""
    import sys

    name = signal.Signals(signum).name
    print(f"{command}: {name}: finishing iteration {iteration + 1}, then saving a checkpoint and stopping{extra}",
          file=sys.stderr, flush=True)
    return name
