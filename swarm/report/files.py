"""Write a run's outputs into a directory: metrics.json, TUM trajectories, map CSVs, plots."""
from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from swarm.core.geometry import yaw_to_quaternion


class OutputError(Exception):
    """The output directory cannot be created or written."""


def prepare_dir(path: str | Path) -> Path:
    """Check that files can be written in ``path``; OutputError otherwise.

    Nothing is left behind: the folders made for the check are removed again, so a run
    that fails before writing leaves no empty output directory. The first write
    (``write_json``, ``write_tum``, ``write_map_csv``, ``write_csv``) makes the folder.
    """
    out = Path(path)
    made = [p for p in (out, *out.parents) if not p.exists()]  # deepest first
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".cslam-write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"cannot write to {out}: {exc.strerror or exc}") from None
    finally:
        for p in made:
            try:
                p.rmdir()
            except OSError:
                break
    return out


def _parent(path: Path) -> Path:
    """``path`` after making its folder (``prepare_dir`` checked that it can be)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def clean_json(obj):
    """Replace NaN/inf by None and numpy scalars by Python numbers, recursively."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_json(path: Path, obj) -> None:
    """Write ``obj`` as JSON atomically (temporary file, then rename)."""
    tmp = _parent(path).with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(clean_json(obj), indent=1))
    os.replace(tmp, path)


def write_tum(path: Path, t: np.ndarray, pose: np.ndarray) -> None:
    """TUM trajectory: ``t x y z qx qy qz qw`` per line; t (T,) [s], pose (T, 3) (z = 0)."""
    q = yaw_to_quaternion(pose[:, 2])
    rows = np.column_stack([t, pose[:, 0], pose[:, 1], np.zeros(len(t)), q])
    line = " ".join(["%.6f"] * rows.shape[1]) + "\n"  # np.savetxt's bytes, one format call (2x faster)
    _parent(path).write_text((line * len(rows)) % tuple(rows.ravel().tolist()))


def write_map_csv(path: Path, ids: np.ndarray, xy: np.ndarray, extra: dict[str, np.ndarray] | None = None) -> None:
    """Landmark map CSV with header ``id,x,y[,extra...]``."""
    cols = [np.asarray(ids, dtype=float), xy[:, 0], xy[:, 1]] + [np.asarray(v, float) for v in (extra or {}).values()]
    header = ",".join(["id", "x", "y"] + list(extra or {}))
    fmt = ["%d", "%.6f", "%.6f"] + ["%.6g"] * len(extra or {})
    np.savetxt(_parent(path), np.column_stack(cols) if len(ids) else np.zeros((0, len(cols))), fmt=fmt,
               delimiter=",", header=header, comments="")


def write_csv(path: Path, rows: list[dict]) -> None:
    """Rows of dicts as CSV (the union of their keys as header, in first-seen order)."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(_parent(path), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
