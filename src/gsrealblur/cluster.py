"""The check a build under the SLURM executor runs before it submits anything: does the controller answer?

Without it, a build started while ``slurmctld`` is down (or on a machine whose SLURM client points at the wrong
controller) submits its first jobs anyway, each ``sbatch`` fails after its connection retries, Snakemake retries
them (``retries:`` in the profile) and stops some 45 s later with the reason buried in a page of ``sbatch``
command lines. ``Snakefile``'s ``onstart`` hook calls :func:`slurm_controller_problem` when the executor is
``slurm`` and stops the build before its first submission with the reason and what to do (the executor plugin's
own start-up queries of the controller, 10 s timeouts each, come first: about 30 s in all with it down).
"""

from __future__ import annotations

import shutil
import subprocess

PING_TIMEOUT_S = 20.0  # scontrol's own connect timeout is MessageTimeout (10 s by default), so it answers within this


def uses_slurm_executor(workflow) -> bool:
    """Whether this Snakemake run submits its jobs to SLURM (``--executor slurm`` / ``workflow/profiles/slurm``)."""
    plugin = getattr(workflow, "executor_plugin", None)
    return plugin is not None and str(plugin.name).removeprefix("snakemake-executor-plugin-") == "slurm"


def slurm_controller_problem(timeout_s: float = PING_TIMEOUT_S) -> str | None:
    """None when ``scontrol ping`` reports a SLURM controller UP; otherwise what is wrong, in words."""
    scontrol = shutil.which("scontrol")
    if scontrol is None:
        return "the SLURM client commands (scontrol, sbatch) are not on PATH: run the build on a login node of the cluster"
    try:
        proc = subprocess.run([scontrol, "ping"], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return f"the SLURM controller did not answer 'scontrol ping' within {timeout_s:g} s"
    lines = [line.strip() for line in (proc.stdout + proc.stderr).splitlines() if line.strip()]
    answer = "; ".join([line for line in lines if line.startswith("Slurmctld")] or lines)  # without the RESTORE banner
    if proc.returncode != 0 or " is UP" not in answer:
        return f"the SLURM controller does not answer (scontrol ping: {answer or f'exit status {proc.returncode}'})"
    return None


def refuse_without_controller(workflow) -> None:
    """Raise a ``RuntimeError`` naming the problem and what to do when this run uses SLURM and no controller answers."""
    if not uses_slurm_executor(workflow):
        return
    problem = slurm_controller_problem()
    if problem:
        raise RuntimeError(f"{problem}. Nothing was submitted. Start the controller (or ask the cluster's administrators), "
                           "check that 'scontrol ping' reports it UP, then rerun; or build on this machine with 'snakemake --cores N' "
                           "instead of '--profile workflow/profiles/slurm'.")
