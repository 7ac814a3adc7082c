"""Which code produced a benchmark record: the git commit of the source tree, if any.

Benchmark records outlive the machine that ran them (they are kept in the
repository, ``docs/records/``), so each one names the code it measured.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

__all__ = ["code_version", "run_info"]


def code_version() -> dict[str, str | bool | None]:
    """``{"version", "commit", "dirty"}`` of the source tree paramcad is imported from.

    commit : full hash of HEAD, or None where the package is not in a git checkout
             (an installed wheel) or git is missing.
    dirty  : the checkout has uncommitted changes to tracked files (None: unknown).
    """
    from paramcad import __version__

    root = Path(__file__).resolve().parents[2]
    out: dict[str, str | bool | None] = {"version": __version__, "commit": None, "dirty": None}
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10)
        if head.returncode != 0:
            return out
        out["commit"] = head.stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=10)
        out["dirty"] = bool(status.stdout.strip()) if status.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def run_info() -> dict[str, object]:
    """Code (:func:`code_version`), UTC start time (ISO 8601), platform and CPU count of a run."""
    import os
    import platform
    from datetime import datetime, timezone

    return {"code": code_version(), "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
