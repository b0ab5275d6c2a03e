"""Process-wide settings of Zenoh's runtime: its logging and its worker threads.

Both must be set before the first session opens; ``protocol.transport.open_session``
calls :func:`reserve_runtime_threads` itself.

Why worker threads matter (found with the partition test, ``tests/test_partition.py``):
Zenoh's TCP links set SO_LINGER to 10 s, so when a link whose peer has become
unreachable is closed (its lease expired, the kernel still holds unsent bytes), the
``close()`` blocks the thread that drops the link for up to 10 s. That is a worker of
Zenoh's RX runtime (seen with gdb), or of its TX or net runtime when the last reference
goes there. The runtimes have one worker per core by default (the TX runtime a single
one): two peers cut off at once stalled every RX thread, and the node stopped receiving
from the peers it could still reach (frames, queries, everything) for 10 s and more; a
blocked TX thread stops the keep-alives to the live peers, whose leases then expire.
With more workers than peers that may be lost at once, the live links keep being served.
``protocol.unlinger`` now clears that SO_LINGER on every TCP socket of the process, so
such a close no longer blocks at all; the spare workers stay as the second line (a
system without ``/proc``, or a link closed before the sweeper saw it).
"""
from __future__ import annotations

import os
import sys

import zenoh

#: worker threads we ask of Zenoh's runtimes; idle workers sleep (a parked thread each)
RUNTIME_THREADS = {"rx": 16, "tx": 8, "net": 8}
_ENV = "ZENOH_RUNTIME"

_log_routed = False


def reserve_runtime_threads(threads: dict[str, int] | None = None) -> str | None:
    """Ask Zenoh's runtimes for worker threads (runtime name -> count) via ``ZENOH_RUNTIME``.

    Default :data:`RUNTIME_THREADS`. Effective only before this process first opens a
    Zenoh session (Zenoh reads the variable when its runtimes start). A
    ``ZENOH_RUNTIME`` the user set is kept as it is. Returns the value now in the
    environment (None if the user's was kept).
    """
    if _ENV in os.environ:
        return None
    spec = ", ".join(f"{name}: (worker_threads: {int(n)})" for name, n in (threads or RUNTIME_THREADS).items())
    os.environ[_ENV] = f"({spec})"
    return os.environ[_ENV]


def quiet_zenoh(level: str | None = None) -> None:
    """Keep Zenoh's logging off stdout so a CLI's JSON output stays clean.

    zenoh-python 1.10 logs nothing until `zenoh.init_log_from_env_or` is called,
    and then it writes to stdout (fd 1). So: with neither `RUST_LOG` set nor
    `level` given, do nothing (Zenoh stays silent). Otherwise point fd 1 at
    stderr, rebind `sys.stdout` to a duplicate of the original stdout, and then
    start Zenoh's logger at `RUST_LOG` (or `level`). Child processes started
    afterwards inherit fd 1 = stderr. Call once, early, before `zenoh.open`.
    """
    global _log_routed
    if _log_routed or (level is None and not os.environ.get("RUST_LOG")):
        return
    sys.stdout.flush()
    real_stdout = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = os.fdopen(real_stdout, "w", buffering=1, encoding="utf-8")
    _log_routed = True
    zenoh.init_log_from_env_or(level or "error")
