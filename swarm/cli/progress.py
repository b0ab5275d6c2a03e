"""Progress of a long run on stderr: a rich bar on a terminal, plain lines every few seconds otherwise.

``enabled``: None (default) picks by the stream (bar on a terminal, lines when piped);
True forces the bar (``--progress``); False is silent (``--no-progress``).
"""
from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable, Iterator
from typing import TextIO

LINE_EVERY_S = 5.0


def progress_line(label: str, done: int, total: int, elapsed: float, unit: str = "") -> str:
    """``LABEL: [UNIT ]DONE/TOTAL (P%), E s elapsed[, ~R s left]``."""
    pct = 100.0 * done / total if total > 0 else 100.0
    text = f"{label}: {unit + ' ' if unit else ''}{done}/{total} ({pct:.0f}%), {elapsed:.1f} s elapsed"
    if 0 < done < total:
        text += f", ~{elapsed * (total - done) / done:.0f} s left"
    return text


def plain_updater(total: int, label: str, stream: TextIO, clock: Callable[[], float],
                  every_s: float = LINE_EVERY_S, unit: str = "") -> Callable[[int], None]:
    """``update(done)`` writing a progress line to ``stream`` at most every ``every_s`` seconds.

    The final update (done == total) writes a closing line when any line was written before.
    """
    t0 = clock()
    state = {"last": t0, "wrote": False, "closed": False}

    def update(done: int) -> None:
        if state["closed"]:
            return
        now, final = clock(), done >= total
        if now - state["last"] >= every_s or (final and state["wrote"]):
            stream.write(progress_line(label, done, total, now - t0, unit) + "\n")
            stream.flush()
            state["last"], state["wrote"] = now, True
        state["closed"] = final

    return update


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


@contextlib.contextmanager
def _rich_bar(total: int, label: str, stream: TextIO, force: bool) -> Iterator[Callable[[int], None]]:
    from rich.console import Console  # lazy: rich ~0.1 s, only to draw the bar on a terminal
    from rich.markup import escape  # lazy: rich
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn  # lazy: rich

    with Progress("[bold]{task.description}", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                  console=Console(file=stream, force_terminal=force or None), transient=True) as bar:
        task = bar.add_task(escape(label), total=total)
        every = max(1, total // 200)

        def update(done: int) -> None:
            if done % every == 0 or done == total:
                bar.update(task, completed=done)

        yield update


@contextlib.contextmanager
def progress_bar(total: int, label: str, enabled: bool | None = None, *, unit: str = "",
                 stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic,
                 every_s: float = LINE_EVERY_S) -> Iterator[Callable[[int], None]]:
    """Yield ``update(done)`` reporting progress on ``stream`` (default stderr).

    A rich bar when ``stream`` is a terminal or ``enabled`` is True (drawn even on a
    non-terminal then, as ``--progress`` asks); plain lines
    (``progress_line``, at most every ``every_s`` seconds of ``clock``) when it is not a
    terminal and ``enabled`` is None; nothing when ``enabled`` is False.
    ``unit`` names what is counted in the plain lines ("step", "seed"; default none).
    """
    stream = sys.stderr if stream is None else stream
    if enabled is False:
        yield lambda done: None
    elif enabled or _isatty(stream):
        with _rich_bar(total, label, stream, bool(enabled)) as update:
            yield update
    else:
        yield plain_updater(total, label, stream, clock, every_s, unit)
