"""The result of a closed-loop run, and its files.

Names follow the original MATLAB package (``time, q, dq, ddq, x, dx, F_ext, tau``) plus the
reference, the pose error, the Jacobian condition number and the divergence flag. Files: ``.npz``
(NumPy) and ``.mat`` (MATLAB/Octave); writes are atomic (temporary file, then rename).
"""

from __future__ import annotations

import dataclasses
import zipfile
from pathlib import Path

import jax
import numpy as np

from jaximp.errors import ResultFileError
from jaximp.files import atomic_write

FORMAT = "jaximp-result"
FORMAT_VERSION = 1


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Result:
    """Sampled closed-loop signals; sample k is the state at ``time[k]`` and what was applied then.

    Attributes (T samples; a leading batch axis when batched):
      time ``(T,)`` s; q, dq, ddq ``(T, nv)`` joint angles, velocities, accelerations;
      x ``(T, 6)`` end-effector pose ``[x, y, z, roll, pitch, yaw]``; R ``(T, 3, 3)`` its rotation;
      dx ``(T, 6)`` end-effector twist ``[v; w]``; F_ext ``(T, 6)`` wrench the environment exerts
      on the end effector (applied, or measured contact), at the ee site, base axes;
      tau ``(T, nv)`` joint torques applied (after delay, dead zone and saturation);
      x_d ``(T, 6)``, R_d ``(T, 3, 3)``, dx_d ``(T, 6)`` the reference; e ``(T, 6)`` pose error
      ``[p_d - p; log(R_d R^T)]``; cond_J ``(T,)`` Jacobian condition number;
      tau_limit ``(nv,)`` motor limits; diverged ``()`` bool; diverged_step ``()`` int, -1 if not.
      After divergence the state is frozen at the last finite sample.

    Example:
      >>> result = jaximp.simulate(arm, ref, gains)            # doctest: +SKIP
      >>> result.q.shape, result.x.shape, bool(result.diverged)  # doctest: +SKIP
      ((5001, 6), (5001, 6), False)
    """

    time: jax.Array
    q: jax.Array
    dq: jax.Array
    ddq: jax.Array
    x: jax.Array
    R: jax.Array
    dx: jax.Array
    F_ext: jax.Array
    tau: jax.Array
    x_d: jax.Array
    R_d: jax.Array
    dx_d: jax.Array
    e: jax.Array
    cond_J: jax.Array
    tau_limit: jax.Array
    diverged: jax.Array
    diverged_step: jax.Array

    def numpy(self) -> "Result":
        """The same result with NumPy arrays."""
        return jax.tree_util.tree_map(np.asarray, self)

    def save(self, path) -> Path:
        """Write to ``path`` (``.npz`` or ``.mat``, by suffix), atomically. Returns the path."""
        path = Path(path)
        arrays = {f.name: np.asarray(getattr(self, f.name)) for f in dataclasses.fields(self)}
        if path.suffix == ".npz":
            arrays["format"] = np.array(FORMAT)
            arrays["format_version"] = np.array(FORMAT_VERSION)
            atomic_write(path, lambda f: np.savez(f, **arrays))
        elif path.suffix == ".mat":
            import scipy.io

            arrays = {k: (v.astype(np.float64) if v.dtype == bool else v) for k, v in arrays.items()}
            arrays["format"] = FORMAT
            arrays["format_version"] = float(FORMAT_VERSION)
            atomic_write(path, lambda f: scipy.io.savemat(f, arrays, oned_as="column", do_compression=True))
        else:
            raise ValueError(f"cannot save a result as {path.suffix!r}; use .npz or .mat")
        return path


def load_result(path) -> Result:
    """Read a result written by :meth:`Result.save` (``.npz`` or ``.mat``).

    Raises:
      ResultFileError: missing, truncated or unreadable file, not a jaximp result, or a format
      version this jaximp cannot read.

    Example:
      >>> result.save("run.mat")               # doctest: +SKIP
      >>> again = load_result("run.mat")       # doctest: +SKIP
    """
    path = Path(path)
    if not path.is_file():
        raise ResultFileError(f"no result file at {str(path)!r}")
    names = [f.name for f in dataclasses.fields(Result)]
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        elif path.suffix == ".mat":
            import scipy.io

            data = scipy.io.loadmat(path, squeeze_me=False)
        else:
            raise ResultFileError(f"{path} is not a .npz or .mat result file")
    except ResultFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ResultFileError(f"{path} is truncated or not a readable {path.suffix} file: {exc}") from exc
    fmt = str(np.asarray(data.get("format", "")).squeeze())
    if fmt != FORMAT:
        raise ResultFileError(f"{path} is not a jaximp result (no format tag {FORMAT!r})")
    version = int(np.asarray(data["format_version"]).squeeze())
    if version != FORMAT_VERSION:
        raise ResultFileError(f"{path} has result format version {version}; this jaximp reads version {FORMAT_VERSION}")
    missing = [n for n in names if n not in data]
    if missing:
        raise ResultFileError(f"{path} lacks the fields {missing}")
    if path.suffix == ".mat":
        data = _from_mat(data)
    return Result(**{n: np.asarray(data[n]) for n in names})


def _from_mat(data: dict) -> dict:
    """Undo MATLAB's 2-D shapes: vectors were saved as columns, scalars as 1x1."""
    out = dict(data)
    for name in ("time", "cond_J", "tau_limit"):
        out[name] = np.asarray(data[name]).reshape(-1)
    out["diverged"] = np.asarray(data["diverged"]).reshape(()).astype(bool)
    out["diverged_step"] = np.asarray(data["diverged_step"]).reshape(()).astype(np.int64)
    return out


ILL_CONDITIONED = 100.0


def ill_conditioned_windows(result: Result, threshold: float = ILL_CONDITIONED) -> list[tuple[float, float]]:
    """``[(t_start, t_end), ...]`` (s) of the stretches where ``cond_J`` exceeded ``threshold``, for
    one (unbatched) result. The default, 100, is ten times the PUMA 560's condition number on the
    default scenario; near a singularity it grows without bound.

    Example:
      >>> ill_conditioned_windows(result)      # doctest: +SKIP
      [(0.468, 0.53)]
    """
    time, bad = np.asarray(result.time), np.asarray(result.cond_J) > threshold
    edges = np.flatnonzero(np.diff(np.r_[0, bad.astype(np.int8), 0]))
    return [(float(time[a]), float(time[b - 1])) for a, b in zip(edges[::2], edges[1::2])]


def health_check(result: Result) -> str:
    """A table of each signal's shape, min and max, and whether the time lengths agree (the
    original's signal-health block). Returns the text.

    Example:
      >>> print(health_check(result))          # doctest: +SKIP
    """
    r = result.numpy()
    T = r.time.shape[-1]
    lines = [f"{'signal':<14}{'shape':<16}{'min':>12}{'max':>12}  finite"]
    ok = True
    for f in dataclasses.fields(r):
        a = np.asarray(getattr(r, f.name))
        if a.ndim and a.dtype != bool and f.name not in ("tau_limit",):
            lines.append(
                f"{f.name:<14}{str(a.shape):<16}{np.nanmin(a):>12.4g}{np.nanmax(a):>12.4g}  {bool(np.all(np.isfinite(a)))}"
            )
            if a.shape[0] != T and f.name != "time":
                ok = False
    lines.append(f"time samples: {T}, all signals {'agree' if ok else 'DISAGREE'} in length")
    if bool(r.diverged):
        lines.append(f"DIVERGED at step {int(r.diverged_step)} (t = {float(r.time[int(r.diverged_step)]):.4f} s)")
    for t0, t1 in ill_conditioned_windows(r):
        lines.append(f"ill-conditioned Jacobian (cond > {ILL_CONDITIONED:g}) from t = {t0:.3f} s to {t1:.3f} s")
    return "\n".join(lines)
