"""File plumbing shared by results, sweeps and tuning runs: atomic writes, and the fingerprints
that let an interrupted sweep or tuning run check that a file it resumes from is its own."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from jaximp.errors import ResultFileError


def atomic_write(path: Path, write) -> None:
    """Call ``write(f)`` on a temporary file next to ``path``, then rename it over ``path``: readers
    (and a process killed mid-write) see the old file or the new one, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes the file private (0600); give it the usual permissions of a new file.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def read_npz(path: Path, fmt: str, version: int, kind: str) -> dict:
    """The arrays of a jaximp ``.npz`` file tagged ``format == fmt``, checked before use.

    Raises:
      ResultFileError: missing, truncated or unreadable file, another format, or another version.
    """
    if not path.is_file():
        raise ResultFileError(f"no {kind} file at {str(path)!r}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:
        raise ResultFileError(f"{path} is truncated or not a readable .npz file: {exc}") from exc
    if str(data.get("format", "")) != fmt:
        raise ResultFileError(f"{path} is not a jaximp {kind} (no format tag {fmt!r})")
    if int(data["format_version"]) != version:
        raise ResultFileError(f"{path} has {kind} format version {int(data['format_version'])}; this jaximp reads {version}")
    return data


def fingerprint(arm, options, arrays) -> str:
    """SHA-256 of what determines a run's numbers: the arm's dynamics, ``repr(options)`` (static
    settings) and the input ``arrays``."""
    h = hashlib.sha256(repr((arm.name, options)).encode())
    m = arm.mj_model
    for a in (m.body_mass, m.body_inertia, m.body_pos, m.body_ipos, m.jnt_axis, m.dof_armature, m.dof_damping, *arrays):
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()
