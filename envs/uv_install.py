"""``uv pip install`` into a virtual environment with pip's own configuration (``make install-extras``).

The extras' environment is ~7 GB of wheels (a CUDA build of torch and its NVIDIA libraries): pip unpacks them on one
core in ~2.5 min (140 s of CPU), uv in ~25 s. uv does not read pip's configuration, so the indexes, find-links
folders, constraints and certificate pip is configured with (``pip config list``: its files and PIP_* variables)
are passed on, and versions are picked from every index alike, as pip does (``--index-strategy
unsafe-best-match``). Bytecode is left to the first import (``make test-extras`` lets Python write it).

    python envs/uv_install.py VENV_PYTHON [uv pip install arguments...]
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

# pip's option -> uv pip install's (each pip value may hold several, separated by whitespace)
OPTIONS = {"index-url": "--index-url", "extra-index-url": "--extra-index-url", "find-links": "--find-links", "constraint": "--constraint"}


def pip_settings(python: str) -> dict[str, list[str]]:
    """The values pip run by ``python`` is configured with, for OPTIONS' keys and the certificate (as in pip, a
    PIP_* variable, listed as ``:env:.name``, wins over the configuration files)."""
    out = subprocess.run([python, "-m", "pip", "config", "list"], capture_output=True, text=True, check=True).stdout
    found: dict[str, tuple[bool, list[str]]] = {}
    for line in out.splitlines():
        key, _, value = line.partition("=")
        name, from_env = key.rpartition(".")[2], key.startswith(":env:")
        if (name in OPTIONS or name == "cert") and (from_env or not found.get(name, (False,))[0]):
            found[name] = (from_env, shlex.split(value)[0].split() if value else [])
    return {name: values for name, (_, values) in found.items()}


def uv_command(python: str, args: list[str]) -> tuple[list[str], dict[str, str]]:
    settings = pip_settings(python)
    uv = Path(python).parent / "uv"
    command = [str(uv), "pip", "install", "--python", python, "--index-strategy", "unsafe-best-match"]
    for name, flag in OPTIONS.items():
        for value in settings.get(name, []):
            if name != "find-links" or value.startswith(("http://", "https://", "file:")) or Path(value).exists():
                command += [flag, value]
    env = dict(os.environ)
    if settings.get("cert") and "SSL_CERT_FILE" not in env:
        env["SSL_CERT_FILE"] = settings["cert"][0]
    return command + args, env


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    command, env = uv_command(argv[0], argv[1:])
    return subprocess.run(command, env=env).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
