"""The conda environments of ``envs/`` (``snakemake --sdm conda``): each parses, every rule that runs a script names
one, and their pins agree with ``pyproject.toml`` and ``requirements-extras.txt``.

Conda cannot be installed on the machines this suite runs on, so no environment is created here: these checks
are what keeps the files true to the tested pins (docs/cluster.md, "Conda environments").
"""

from __future__ import annotations

import re
import sys
import tomllib
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement

from conftest import ROOT

ENVS = ROOT / "envs"
RULES = ROOT / "workflow" / "rules"
CORE = "gsrealblur.yaml"
# env file -> (the extras' packages it adds, the pyproject extras that admit them)
EXTRA_SETS = {
    "gsrealblur-learned.yaml": ({"torch", "torchvision", "pyiqa", "lpips", "ultralytics", "opencv-python"}, ("iqa", "detect")),
    "gsrealblur-gsplat.yaml": ({"torch", "gsplat"}, ("cuda",)),
}


def pip_requirements(env: dict) -> dict[str, Requirement]:
    """Package name -> requirement of an environment's pip list (the local install ``-e ..`` left out)."""
    pip = [d["pip"] for d in env["dependencies"] if isinstance(d, dict) and "pip" in d]
    assert len(pip) == 1, "one pip list per environment"
    reqs = [Requirement(line) for line in pip[0] if not line.startswith("-")]
    return {r.name.lower(): r for r in reqs}


def by_name(lines: list[str]) -> dict[str, Requirement]:
    reqs = [Requirement(line.split("#")[0].strip()) for line in lines if line.split("#")[0].strip()]
    return {r.name.lower(): r for r in reqs}


def rule_blocks(text: str) -> dict[str, str]:
    """Rule name -> its text, for every ``rule X:`` of a rule file."""
    parts = re.split(r"^rule (\w+):", text, flags=re.M)
    return dict(zip(parts[1::2], parts[2::2]))


def conda_env_of(block: str) -> str | None:
    match = re.search(r"^    conda:\s*\n\s+\"([^\"]+)\"", block, flags=re.M)
    return match.group(1) if match else None


def env_files() -> list[Path]:
    return sorted(ENVS.glob("*.yaml"))


def test_the_environments_parse_and_install_this_clone():
    assert [p.name for p in env_files()] == sorted([CORE, *EXTRA_SETS])
    for path in env_files():
        env = yaml.safe_load(path.read_text())
        assert env["name"] == path.stem and "conda-forge" in env["channels"], path.name
        assert any(isinstance(d, str) and d.startswith("python") for d in env["dependencies"]), path.name
        pip = next(d["pip"] for d in env["dependencies"] if isinstance(d, dict))
        assert "-e .." in pip, f"{path.name}: installs the project from the clone (pip runs beside the file)"
        pip_requirements(env)  # every line a valid requirement


def test_every_rule_with_a_script_names_an_environment_that_exists():
    used = set()
    rules = {}
    for path in sorted(RULES.glob("*.smk")):
        for name, block in rule_blocks(path.read_text()).items():
            rules[name] = block
            if "    script:" not in block:
                continue
            env = conda_env_of(block)
            assert env, f"{path.name}: rule {name} runs a script but has no conda: directive"
            target = (path.parent / env).resolve()
            assert target.parent == ENVS.resolve() and target.is_file(), f"{path.name}: rule {name}'s conda env {env} is not a file in envs/"
            used.add(target.name)
    assert len(rules) >= 20 and "refine_bpr" in rules  # the parse saw the rules
    assert used == {p.name for p in env_files()}, "an environment file no rule uses"


def test_the_pins_agree_with_pyproject_and_the_tested_extras():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core_pins = by_name(project["dependencies"] + project["optional-dependencies"]["heic"])
    tested = by_name((ROOT / "requirements-extras.txt").read_text().splitlines())
    core = pip_requirements(yaml.safe_load((ENVS / CORE).read_text()))
    assert {k: str(v) for k, v in core.items()} == {k: str(v) for k, v in core_pins.items()}, "envs/gsrealblur.yaml against pyproject.toml"
    for name, (added, extras) in EXTRA_SETS.items():
        env = pip_requirements(yaml.safe_load((ENVS / name).read_text()))
        assert set(env) == (set(core) - {"torch"}) | added, name
        for pkg in set(core) - {"torch"}:
            assert str(env[pkg]) == str(core[pkg]), f"{name}: {pkg} pinned as {env[pkg]}, pyproject.toml says {core[pkg]}"
        for pkg in added:
            assert str(env[pkg]) == str(tested[pkg]), f"{name}: {pkg} pinned as {env[pkg]}, requirements-extras.txt says {tested[pkg]}"
        admitted = by_name([d for extra in extras for d in project["optional-dependencies"][extra]])
        for pkg, req in admitted.items():
            version = next(iter(env[pkg].specifier)).version
            assert req.specifier.contains(version), f"{name}: {pkg}=={version} is outside pyproject.toml's extra ({req})"


@pytest.mark.parametrize("broken, message", [
    ("numpy>=1.26", "pyproject.toml"),
    ("gsplat==1.5.3", "requirements-extras.txt"),
])
def test_the_pin_check_fails_on_a_changed_pin(monkeypatch, tmp_path, broken, message):
    """The check itself: a pin changed in one file is caught, naming the file it disagrees with."""
    import shutil

    envs = tmp_path / "envs"
    shutil.copytree(ENVS, envs)
    for path in envs.glob("*.yaml"):
        path.write_text(path.read_text().replace(f"      - {broken}\n", f"      - {broken.split('=')[0].rstrip('><')}>=0.1\n"))
    monkeypatch.setattr(sys.modules[__name__], "ENVS", envs)
    with pytest.raises(AssertionError, match=message):
        test_the_pins_agree_with_pyproject_and_the_tested_extras()


def test_the_extras_install_hands_pips_configuration_to_uv(tmp_path, monkeypatch):
    """envs/uv_install.py (make install-extras): pip's indexes, find-links, constraints and certificate reach uv's
    command line, a PIP_* variable (``:env:``) wins over pip's files whichever is listed first, a find-links folder
    that does not exist is left out, and versions are picked from every index alike, as pip does."""
    import importlib.util
    import stat

    spec = importlib.util.spec_from_file_location("uv_install", ROOT / "envs" / "uv_install.py")
    uv_install = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(uv_install)
    (tmp_path / "wheels").mkdir()
    listing = [":env:.find-links='/no/such/folder'", "global.cert='/etc/ssl/certs/ca.crt'", "global.constraint='/etc/pip/constraints.txt'",
               "global.extra-index-url='file:///opt/a/simple https://mirror.example/simple'", f"global.find-links='{tmp_path / 'wheels'}'",
               "user.index-url='https://pypi.example/simple'", ":env:.index-url='https://env.example/simple'", "global.timeout='60'"]
    python = tmp_path / "bin" / "python"
    python.parent.mkdir()
    python.write_text("#!/bin/sh\n[ \"$*\" = '-m pip config list' ] || exit 9\n" + "".join(f"echo \"{line}\"\n" for line in listing))
    python.chmod(python.stat().st_mode | stat.S_IEXEC)
    monkeypatch.delenv("SSL_CERT_FILE", raising=False)
    command, env = uv_install.uv_command(str(python), ["-r", "reqs.txt"])
    assert command == [str(tmp_path / "bin" / "uv"), "pip", "install", "--python", str(python), "--index-strategy", "unsafe-best-match",
                       "--index-url", "https://env.example/simple", "--extra-index-url", "file:///opt/a/simple",
                       "--extra-index-url", "https://mirror.example/simple", "--constraint", "/etc/pip/constraints.txt", "-r", "reqs.txt"]
    assert env["SSL_CERT_FILE"] == "/etc/ssl/certs/ca.crt"
