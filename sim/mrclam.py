"""Loader for the UTIAS Multi-Robot Cooperative Localization and Mapping dataset (MRCLAM).

Leung, Halpern, Barfoot, Liu, IJRR 30(8):969-974, 2011. Each of the nine runs is a folder of
17 whitespace-separated text files with ``#`` header lines (the originals use CRLF and tabs):

* ``Barcodes.dat``: subject #, barcode #  (subjects 1-5 are the robots, 6-20 the landmarks)
* ``Landmark_Groundtruth.dat``: subject #, x [m], y [m], x std-dev [m], y std-dev [m]
* ``RobotN_Groundtruth.dat``: time [s], x [m], y [m], orientation [rad]
* ``RobotN_Odometry.dat``: time [s], forward velocity [m/s], angular velocity [rad/s]
* ``RobotN_Measurement.dat``: time [s], barcode #, range [m], bearing [rad]
  (the column header says "Subject #" but the file holds *barcode* numbers).

``load_run(folder)`` parses all of them into frozen dataclasses of read-only numpy arrays.
Times are kept as the original Unix seconds; ``MrclamRun.t0`` (the earliest ground-truth
time) is the offset that ``sim.replay`` subtracts.

Every failure at this boundary -- a missing, unreadable or malformed file, or an inconsistent
barcode/landmark table -- raises ``DatasetError``; its message names the file and, for content
errors, the 1-based line number (``"Robot3_Odometry.dat line 1234: expected 3 numbers, got 2"``).
``DatasetError`` and the per-file parser ``read_table`` live in ``sim.mrclam_files`` (which
describes the vectorised parsing) and are re-exported here.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import numpy as np

from sim.mrclam_files import DatasetError, _int_column, _readonly, _time_sorted, read_table

__all__ = [
    "DatasetError",
    "Measurements",
    "RobotData",
    "Landmarks",
    "MrclamRun",
    "ROBOT_IDS",
    "ROBOT_SUBJECTS",
    "load_run",
    "read_table",
]

ROBOT_IDS: tuple[str, ...] = ("r1", "r2", "r3", "r4", "r5")
"""Robot ids used throughout cslam; robot ``"rN"`` is MRCLAM subject N (files ``RobotN_*``)."""

ROBOT_SUBJECTS: tuple[int, ...] = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class Measurements:
    """One robot's range-bearing measurements of known subjects, in time order.

    t : (K,) time [s] (Unix). subject : (K,) int subject # (1-5 robots, 6-20 landmarks).
    range : (K,) [m]. bearing : (K,) [rad]. is_robot : (K,) bool, True where the subject is a
    robot (kept for completeness; the landmark filter ignores and counts them).
    barcode : (K,) int, the barcode # as written in the file.
    """

    t: np.ndarray
    subject: np.ndarray
    range: np.ndarray
    bearing: np.ndarray
    is_robot: np.ndarray
    barcode: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass(frozen=True)
class RobotData:
    """All data of one robot.

    id : ``"r1".."r5"``. subject : its subject #.
    odometry : (T, 3) [t, v [m/s], omega [rad/s]] -- the velocity commands, time-sorted.
    measurements : see ``Measurements`` (rows with unknown barcodes removed).
    groundtruth : (G, 4) [t, x [m], y [m], theta [rad]] from Vicon, time-sorted.
    """

    id: str
    subject: int
    odometry: np.ndarray
    measurements: Measurements
    groundtruth: np.ndarray


@dataclass(frozen=True)
class Landmarks:
    """Ground truth of the landmarks, sorted by subject #.

    subject : (L,) int. xy : (L, 2) [m]. std : (L, 2) x/y std-dev of the survey [m].
    The landmark *index* used by the filter is the position in these arrays
    (Dataset6: subject 6 -> 0, ..., 20 -> 14).
    """

    subject: np.ndarray
    xy: np.ndarray
    std: np.ndarray

    def __len__(self) -> int:
        return int(self.subject.shape[0])

    def index_of(self, subject: np.ndarray) -> np.ndarray:
        """Landmark indices (same shape) of ``subject`` numbers; -1 where not a landmark."""
        subject = np.asarray(subject)
        pos = np.searchsorted(self.subject, subject)
        pos = np.clip(pos, 0, len(self) - 1)
        return np.where(self.subject[pos] == subject, pos, -1)


@dataclass(frozen=True)
class MrclamRun:
    """One MRCLAM run.

    folder : where it was loaded from. robots : id -> ``RobotData`` (``"r1".."r5"``).
    landmarks : ``Landmarks``. barcodes : barcode # -> subject #.
    dropped : id -> number of measurement rows removed because their barcode is not in
        ``Barcodes.dat`` (or maps to a subject that is neither a robot nor a landmark).
    t0 : the run's start time [s, Unix] = earliest ground-truth timestamp of any robot.
    """

    folder: str
    robots: Mapping[str, RobotData]
    landmarks: Landmarks
    barcodes: Mapping[int, int]
    dropped: Mapping[str, int]
    t0: float

    def robot(self, robot: str | int) -> RobotData:
        """``RobotData`` by id (``"r3"``) or subject number (3)."""
        key = f"r{robot}" if isinstance(robot, (int, np.integer)) else robot
        try:
            return self.robots[key]
        except KeyError:
            raise KeyError(f"unknown robot {robot!r}; have {sorted(self.robots)}") from None


def _load_barcodes(folder: Path) -> dict[int, int]:
    name = "Barcodes.dat"
    data, lines = read_table(folder / name, 2)
    subj = _int_column(name, data, lines, 0, "subject #")
    code = _int_column(name, data, lines, 1, "barcode #")
    out: dict[int, int] = {}
    seen_subj: set[int] = set()
    for s, c, ln in zip(subj.tolist(), code.tolist(), lines.tolist()):
        if c in out:
            raise DatasetError(name, f"barcode {c} listed twice", ln)
        if s in seen_subj:
            raise DatasetError(name, f"subject {s} listed twice", ln)
        out[c] = s
        seen_subj.add(s)
    missing = [s for s in ROBOT_SUBJECTS if s not in seen_subj]
    if missing:
        raise DatasetError(name, f"no barcode for robot subject(s) {missing}")
    return out


def _load_landmarks(folder: Path, barcodes: Mapping[int, int]) -> Landmarks:
    name = "Landmark_Groundtruth.dat"
    data, lines = read_table(folder / name, 5)
    subj = _int_column(name, data, lines, 0, "subject #")
    known = set(barcodes.values())
    for s, ln in zip(subj.tolist(), lines.tolist()):
        if s in ROBOT_SUBJECTS:
            raise DatasetError(name, f"subject {s} is a robot, not a landmark", ln)
        if s not in known:
            raise DatasetError(name, f"subject {s} has no barcode in Barcodes.dat", ln)
    order = np.argsort(subj, kind="stable")
    subj, data, lines = subj[order], data[order], lines[order]
    dup = np.flatnonzero(subj[1:] == subj[:-1])
    if dup.size:
        raise DatasetError(name, f"subject {subj[dup[0]]} listed twice", int(lines[dup[0] + 1]))
    return Landmarks(subject=_readonly(subj), xy=_readonly(data[:, 1:3]), std=_readonly(data[:, 3:5]))


def _load_robot(folder: Path, n: int, barcodes: Mapping[int, int], landmarks: Landmarks) -> tuple[RobotData, int]:
    gt, _ = read_table(folder / f"Robot{n}_Groundtruth.dat", 4)
    odo, _ = read_table(folder / f"Robot{n}_Odometry.dat", 3)
    mname = f"Robot{n}_Measurement.dat"
    meas, mlines = read_table(folder / mname, 4, allow_empty=True)  # a robot may see nothing
    code = _int_column(mname, meas, mlines, 1, "barcode #")

    # barcode -> subject (vectorised through a lookup table); unknown -> 0
    max_code = max(int(code.max(initial=0)), max(barcodes))
    lut = np.zeros(max_code + 1, dtype=np.int64)
    for c, s in barcodes.items():
        if c >= 0:
            lut[c] = s
    subj = np.where((code >= 0) & (code <= max_code), lut[np.clip(code, 0, max_code)], 0)
    is_robot = np.isin(subj, ROBOT_SUBJECTS)
    keep = is_robot | (landmarks.index_of(subj) >= 0)
    dropped = int((~keep).sum())
    meas, subj, code, is_robot = meas[keep], subj[keep], code[keep], is_robot[keep]
    if meas.shape[0] > 1 and np.any(meas[1:, 0] < meas[:-1, 0]):
        order = np.argsort(meas[:, 0], kind="stable")
        meas, subj, code, is_robot = meas[order], subj[order], code[order], is_robot[order]

    m = Measurements(
        t=_readonly(meas[:, 0]),
        subject=_readonly(subj),
        range=_readonly(meas[:, 2]),
        bearing=_readonly(meas[:, 3]),
        is_robot=_readonly(is_robot),
        barcode=_readonly(code),
    )
    rid = f"r{n}"
    return (
        RobotData(
            id=rid,
            subject=n,
            odometry=_readonly(_time_sorted(odo)),
            measurements=m,
            groundtruth=_readonly(_time_sorted(gt)),
        ),
        dropped,
    )


def load_run(folder: str | Path) -> MrclamRun:
    """Load one MRCLAM run folder (e.g. ``.../MRCLAM_Dataset6``); raises ``DatasetError``.

    Measurement rows whose barcode is unknown are removed and counted in ``dropped``;
    measurements of robots are kept and flagged (``Measurements.is_robot``). Rows of every
    time series are stably sorted by time (the originals already are).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(folder.name or str(folder), f"run folder not found ({folder})")
    barcodes = _load_barcodes(folder)
    landmarks = _load_landmarks(folder, barcodes)
    robots: dict[str, RobotData] = {}
    dropped: dict[str, int] = {}
    for n in ROBOT_SUBJECTS:
        rd, nd = _load_robot(folder, n, barcodes, landmarks)
        robots[rd.id] = rd
        dropped[rd.id] = nd
    t0 = min(float(r.groundtruth[0, 0]) for r in robots.values())
    return MrclamRun(
        folder=str(folder),
        robots=MappingProxyType(robots),
        landmarks=landmarks,
        barcodes=MappingProxyType(barcodes),
        dropped=MappingProxyType(dropped),
        t0=t0,
    )
