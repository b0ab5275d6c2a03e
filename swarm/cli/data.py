"""``cslam data mrclam RUN DIR``: fetch one run of the public UTIAS MRCLAM dataset.

Downloads ``MRCLAM{RUN}.zip`` from the dataset's FTP server (or takes ``--from ZIP_OR_URL``),
checks it, unpacks it to ``DIR/DatasetRUN`` (the folder ``--dataset mrclam:`` reads) and
prints where it went and the command that replays it. See docs/data.md.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Self, TextIO

from sim.mrclam import DatasetError
from sim.mrclam_fetch import (ARCHIVE_NAME, PUBLIC_BASE_URL, SITE_URL, TIMEOUT_S, FetchError, fetch_run, is_complete,
                              target_dir)
from swarm.cli.common import HelpFormatter

PLAIN_EVERY_S = 3.0


def add_parser(sub) -> argparse.ArgumentParser:
    """Register ``data`` and its ``mrclam`` sub-subcommand."""
    p = sub.add_parser("data", help="download a public dataset (UTIAS MRCLAM)",
                       description="Download public datasets into the layout cslam reads.",
                       formatter_class=HelpFormatter)
    dsub = p.add_subparsers(dest="dataset", required=True, metavar="DATASET")
    m = dsub.add_parser(
        "mrclam", help="fetch one run of the UTIAS MRCLAM dataset",
        description=f"Fetch run RUN (1-9) of the UTIAS Multi-Robot Cooperative Localization and Mapping "
                    f"dataset ({SITE_URL}; cite Leung et al., IJRR 30(8), 2011), check it and unpack it to "
                    f"DIR/DatasetRUN. Then: cslam simulate --dataset mrclam:DIR/DatasetRUN",
        formatter_class=HelpFormatter)
    m.add_argument("run_number", type=int, metavar="RUN", help="run number, 1-9")
    m.add_argument("dir", metavar="DIR", help="parent folder (created if needed); the run goes to DIR/DatasetRUN")
    m.add_argument("--from", dest="source", metavar="ZIP_OR_URL", default=None,
                   help=f"a zip you downloaded by hand (path or file:// URL) or another URL "
                        f"(default: {PUBLIC_BASE_URL}MRCLAM{{RUN}}.zip)")
    m.add_argument("--force", action="store_true",
                   help="replace an existing DIR/DatasetRUN (default: leave a complete one alone)")
    m.add_argument("--timeout", type=float, default=TIMEOUT_S,
                   help=f"seconds to wait for the server (default {TIMEOUT_S:g})")
    m.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="force the progress bar on/off (default: a bar on a terminal, a plain line "
                        f"every {PLAIN_EVERY_S:g} s otherwise)")
    m.set_defaults(run=run)
    return p


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


class DownloadProgress:
    """``progress(done, total)`` for ``fetch_run``: a rich bar or plain lines on ``stream``.

    ``enabled`` None: a bar if ``stream`` is a terminal, else a line every ``every`` seconds;
    True: always the bar; False: silent. Nothing is shown until the first call.
    """

    def __init__(self, label: str, enabled: bool | None = None, stream: TextIO | None = None,
                 every: float = PLAIN_EVERY_S):
        self.label, self.every = label, every
        self.stream = stream if stream is not None else sys.stderr
        self.mode = "off" if enabled is False else "bar" if enabled or self.stream.isatty() else "plain"
        self._bar = self._task = None
        self._last = None
        self._done, self._total = 0, None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.stop()
        elif self.mode == "plain" and self._last is not None and exc[0] is None:
            self._line("done")

    def _line(self, what: str) -> None:
        of = f" of {_mb(self._total)}" if self._total else ""
        print(f"{self.label}: {what} {_mb(self._done)}{of}", file=self.stream, flush=True)
        self._last = time.monotonic()

    def __call__(self, done: int, total: int | None) -> None:
        self._done, self._total = done, total
        if self.mode == "bar":
            self._draw(done, total)
        elif self.mode == "plain" and (self._last is None or time.monotonic() - self._last >= self.every):
            self._line("downloaded")

    def _draw(self, done: int, total: int | None) -> None:
        if self._bar is None:
            from rich.console import Console  # lazy: rich ~0.1 s, only to draw the bar on a terminal
            from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn  # lazy: rich

            self._bar = Progress("[bold]{task.description}", BarColumn(), DownloadColumn(), TransferSpeedColumn(),
                                 console=Console(file=self.stream), transient=True)
            self._bar.start()
            self._task = self._bar.add_task(self.label, total=total)
        self._bar.update(self._task, completed=done, total=total)
        if total is not None and done >= total:  # downloaded: drop the bar before unpacking
            self._bar.stop()


def run(args) -> int:
    """Fetch the run (``DatasetError`` on any failure: exit code 2) and print where it is."""
    target = target_dir(args.dir, args.run_number)  # DatasetError for a run outside 1..9
    use = f"use it with: cslam simulate --dataset mrclam:{target}"
    if is_complete(target) and not args.force:
        print(f"{target} already holds MRCLAM run {args.run_number}; left alone (--force fetches it again)")
        print(use)
        return 0
    label = f"MRCLAM run {args.run_number}"
    try:
        with DownloadProgress(label, args.progress) as progress:
            fetch_run(args.run_number, Path(args.dir), progress=progress, source=args.source,
                      force=args.force, timeout=args.timeout)
    except FetchError as exc:
        name = ARCHIVE_NAME.format(run=args.run_number)
        raise DatasetError(exc.file, f"{exc.detail}; you can download {name} by hand (see {SITE_URL}) "
                                     "and pass it with --from FILE") from None
    size = sum(p.stat().st_size for p in target.iterdir() if p.is_file())
    print(f"put MRCLAM run {args.run_number} in {target} ({_mb(size)})")
    print(use)
    return 0
