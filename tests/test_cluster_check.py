"""The SLURM controller check of a build under the slurm executor (gsrealblur.cluster), against stand-in scontrol
commands: it runs in every `make test`, the real cluster is tests/test_cluster.py's."""

import os
from types import SimpleNamespace

import pytest

from gsrealblur import cluster


def fake_scontrol(folder, output: str, status: int, sleep_s: float = 0.0) -> None:
    script = folder / "scontrol"
    script.write_text(f"#!/bin/sh\n/bin/sleep {sleep_s}\n/bin/cat <<'EOF'\n{output}\nEOF\nexit {status}\n")
    script.chmod(0o755)


def test_an_answering_controller_passes_and_a_silent_one_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    assert "not on PATH" in cluster.slurm_controller_problem()
    fake_scontrol(tmp_path, "Slurmctld(primary) at head is UP", 0)
    assert cluster.slurm_controller_problem() is None
    fake_scontrol(tmp_path, "Slurmctld(primary) at head is DOWN\n*****\n** RESTORE SLURMCTLD DAEMON TO SERVICE **\n*****", 1)
    assert cluster.slurm_controller_problem() == "the SLURM controller does not answer (scontrol ping: Slurmctld(primary) at head is DOWN)"
    fake_scontrol(tmp_path, "Slurmctld(primary) at head is DOWN", 0)  # exit status 0 alone is not an answer
    assert cluster.slurm_controller_problem() == "the SLURM controller does not answer (scontrol ping: Slurmctld(primary) at head is DOWN)"
    fake_scontrol(tmp_path, "", 1)
    assert cluster.slurm_controller_problem() == "the SLURM controller does not answer (scontrol ping: exit status 1)"
    fake_scontrol(tmp_path, "Slurmctld(primary) at head is UP", 0, sleep_s=5)
    assert cluster.slurm_controller_problem(timeout_s=0.5) == "the SLURM controller did not answer 'scontrol ping' within 0.5 s"


def test_only_a_slurm_build_is_refused_and_the_message_says_what_to_do(tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path) + os.pathsep + os.environ["PATH"])
    fake_scontrol(tmp_path, "Slurmctld(primary) at head is DOWN", 1)
    local = SimpleNamespace(executor_plugin=None)
    other = SimpleNamespace(executor_plugin=SimpleNamespace(name="snakemake-executor-plugin-kubernetes"))
    slurm = SimpleNamespace(executor_plugin=SimpleNamespace(name="slurm"))
    for workflow in (local, other):
        assert not cluster.uses_slurm_executor(workflow)
        cluster.refuse_without_controller(workflow)  # no check without SLURM
    assert cluster.uses_slurm_executor(slurm)
    with pytest.raises(RuntimeError, match=r"controller does not answer \(scontrol ping: Slurmctld\(primary\) at head is DOWN\)\. "
                                           r"Nothing was submitted\..*snakemake --cores N"):
        cluster.refuse_without_controller(slurm)
    fake_scontrol(tmp_path, "Slurmctld(primary) at head is UP", 0)
    cluster.refuse_without_controller(slurm)
