"""Which code produced a result: the package's version and, when it runs from a git checkout, the commit
of that checkout and whether it had uncommitted changes to tracked files. Benchmarks write it into their
JSON; nothing here reads the clock."""

from __future__ import annotations

import subprocess
from pathlib import Path

from gsrealblur import __version__

PACKAGE_ROOT = Path(__file__).resolve().parents[2]  # src/gsrealblur/provenance.py -> the checkout (editable install)


def _git(root: Path, *args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):  # no git on this machine
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def source_commit(root: Path | None = None) -> tuple[str | None, bool | None]:
    """(commit, dirty) of the git checkout at ``root`` (default: the one this package is imported from);
    (None, None) when that is not a git checkout or git is missing. dirty: tracked files differ from the commit."""
    if root is None:
        if not (PACKAGE_ROOT / "src" / "gsrealblur").is_dir():  # installed as a wheel: not the checkout's code
            return None, None
        root = PACKAGE_ROOT
    root = Path(root)
    commit = _git(root, "rev-parse", "HEAD")
    if commit is None:
        return None, None
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return commit, None if status is None else bool(status)


def provenance(root: Path | None = None) -> dict:
    """``{"package": "gsrealblur", "version": ..., "commit": ... or None, "dirty": ... or None}``."""
    commit, dirty = source_commit(root)
    return {"package": "gsrealblur", "version": __version__, "commit": commit, "dirty": dirty}


def provenance_line(record: dict) -> str:
    """One line for a Markdown table's notes: ``gsrealblur 0.1.0, commit 1234abcd (uncommitted changes)``."""
    text = f"{record['package']} {record['version']}"
    if record.get("commit"):
        text += f", commit {record['commit'][:12]}" + (" (with uncommitted changes)" if record.get("dirty") else "")
    else:
        text += ", commit unknown (not a git checkout)"
    return text
