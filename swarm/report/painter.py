"""Draw a run's PNGs (map.png, errors.png) in this process or in child processes started early.

matplotlib takes ~0.35 s to import and a figure 0.3-0.5 s to draw on a 2-core machine: with the
plots drawn after the run, they were a third of ``cslam simulate paper-square``. ``Painters``
starts a child (``python -m swarm.report.painter``) before the run. It imports matplotlib while
the run goes on, then waits for the ``PlotJob`` on stdin (pickled by its parent). When it comes,
the child forks: it draws map.png while its fork draws errors.png, side by side, after one import.

The child runs in its own session, so a Ctrl-C at the terminal reaches only the parent, which
kills it when it leaves the ``with`` block. A child whose parent died reads the end of its stdin
and exits without drawing.
"""
from __future__ import annotations

import enum
import os
import pickle
import subprocess
import sys
import traceback
from pathlib import Path
from typing import NamedTuple, Protocol

import numpy as np

from swarm.report.files import OutputError
from swarm.report.plots import FusedView

CANNOT_WRITE = 3  # a child's exit code when its PNG could not be written (its message on stderr)


class Figure(enum.Enum):
    """The PNGs of a run."""

    MAP = "map.png"
    ERRORS = "errors.png"


class PlotJob(NamedTuple):
    """What both figures draw: ``swarm.report.plots.map_figure``'s and ``errors_figure``'s arguments.

    out : the output directory; truth : (M, 2) true landmarks [m]; traj_est / traj_true : robot
    id -> (T, 3) poses; maps : robot id -> (ids (K,), xy (K, 2)); fused : the fused map drawn
    (None without fusion); faults : robot id -> note; curve : metrics.json's "curve";
    rendezvous : the first rendezvous step or None.
    """

    out: Path
    truth: np.ndarray
    traj_est: dict
    traj_true: dict
    maps: dict
    fused: FusedView | None
    faults: dict[str, str]
    curve: dict
    rendezvous: int | None


class PlotError(RuntimeError):
    """A child died drawing its figure (its error output is in the message)."""


class Painter(Protocol):
    """Draws a PlotJob's figures; returns the PNGs' paths in ``Figure`` order."""

    def draw(self, job: PlotJob) -> list[Path]: ...


def draw_one(job: PlotJob, figure: Figure) -> Path:
    """Draw ``figure`` of ``job`` into job.out; returns its path."""
    from swarm.report.plots import plot_errors, plot_map  # noqa: PLC0415  lazy: matplotlib

    path = job.out / figure.value
    if figure is Figure.MAP:
        plot_map(path, job.truth, job.traj_est, job.traj_true, job.maps, job.fused, job.faults)
    else:
        plot_errors(path, job.curve, job.rendezvous)
    return path


class InlinePainter:
    """Draws both figures here, one after the other (``cslam up``, ``cslam evaluate``, tests)."""

    def draw(self, job: PlotJob) -> list[Path]:
        """Draw map.png then errors.png; returns their paths."""
        return [draw_one(job, f) for f in Figure]


class Painters:
    """The drawing child, started on entering the ``with`` block (see the module doc)."""

    def __init__(self) -> None:
        self._child: subprocess.Popen | None = None

    def __enter__(self) -> "Painters":
        self._child = subprocess.Popen([sys.executable, "-m", "swarm.report.painter"], stdin=subprocess.PIPE,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        return self

    def draw(self, job: PlotJob) -> list[Path]:
        """Hand ``job`` to the child and wait for it; returns the PNGs' paths.

        OutputError if a PNG could not be written, PlotError if the child failed otherwise."""
        child, self._child = self._child, None
        try:
            child.stdin.write(pickle.dumps(job, protocol=pickle.HIGHEST_PROTOCOL))
            child.stdin.close()
        except BrokenPipeError:  # it died before the job: its exit code and stderr say why
            pass
        err = child.stderr.read().decode(errors="replace").strip()
        code = child.wait()
        child.stderr.close()
        if code == CANNOT_WRITE:
            raise OutputError(err)
        if code != 0:
            raise PlotError(f"drawing the plots failed (exit code {code}):\n{err}")
        return [job.out / f.value for f in Figure]

    def __exit__(self, *exc) -> None:
        if self._child is not None:
            self._child.kill()
            self._child.wait()
            self._child.stdin.close()
            self._child.stderr.close()
            self._child = None


def _draw_or_code(job: PlotJob, figure: Figure) -> int:
    """Draw ``figure``; the exit code: 0, CANNOT_WRITE (message on stderr) or 1 (traceback on stderr)."""
    try:
        draw_one(job, figure)
    except OSError as exc:
        print(f"cannot write {figure.value}: {exc}", file=sys.stderr)
        return CANNOT_WRITE
    except Exception:  # noqa: BLE001  reported to the parent by the exit code and stderr
        traceback.print_exc()
        return 1
    return 0


def _child() -> int:
    """The child's life: import matplotlib, read one PlotJob from stdin, fork, draw a figure each."""
    import swarm.report.plots as plots  # noqa: PLC0415  the import this child exists to do early

    plots.pyplot()
    data = sys.stdin.buffer.read()
    if not data:  # the parent left without a job
        return 0
    job = pickle.loads(data)
    pid = os.fork()  # after the import: both draw at once, neither imports again
    if pid == 0:
        sys.stderr.flush()
        os._exit(_draw_or_code(job, Figure.ERRORS))
    code = _draw_or_code(job, Figure.MAP)
    other = os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1])
    return CANNOT_WRITE if CANNOT_WRITE in (code, other) else max(code, other)


if __name__ == "__main__":
    sys.exit(_child())
