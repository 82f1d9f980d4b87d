"""Where a study's processes run: here (`local`) or as Ray tasks (`ray`).

A study is a chain of `softtrack train` / `softtrack evaluate` processes whose bookkeeping
(study_state.json, the pre-registration, the gates) stays with the driver. An executor only runs one
process to its end and returns its exit status: the local one as a subprocess, the Ray one as a Ray
task that starts the same command line on a worker with the resources the step asks for (CPUs, GPUs).
Because every step's result is a run directory on disk and the state file says which steps are done,
a driver that dies is restarted with the same `softtrack study` command and continues where it
stopped, whichever executor ran the steps. Ray workers must see the study directory and the same
Python environment: the same machine, or a cluster with a shared filesystem and the package installed.
"""

from __future__ import annotations

import os
import socket
import subprocess
from dataclasses import dataclass

from softtrack.errors import InputError


class ExecutorInputError(InputError):
    """An executor that cannot start (Ray missing, a bad address)."""


@dataclass(frozen=True)
class Resources:
    """What one step asks of the machine that runs it."""
    cpus: float = 1.0
    gpus: float = 0.0


def _run_process(argv: list[str], cwd: str, env: dict) -> tuple[int, str]:
    """Run one command line to its end: (exit status, host name)."""
    proc = subprocess.run(argv, cwd=cwd, env=env)
    return proc.returncode, socket.gethostname()


class LocalExecutor:
    name = "local"

    def run(self, argv: list[str], resources: Resources) -> tuple[int, str]:
        return _run_process(argv, os.getcwd(), dict(os.environ))

    def describe(self) -> dict:
        return {"executor": "local", "host": socket.gethostname()}

    def close(self) -> None:
        pass


class RayExecutor:
    """Each step a Ray task (``num_cpus`` / ``num_gpus`` from its Resources, no retries: a failed step
    is the study's to handle, as with the local executor). ``address`` None starts a local Ray
    instance with this machine's CPUs; otherwise it joins the cluster at ``address``."""
    name = "ray"

    def __init__(self, address: str | None = None):
        try:
            import ray
        except ImportError as e:
            raise ExecutorInputError("--executor ray needs Ray: pip install 'softtrack[cluster]' "
                                     "(or `make test`, whose environment has it)") from e
        self.ray, self.address = ray, address
        try:
            ray.init(address=address, include_dashboard=False, ignore_reinit_error=True, log_to_driver=True,
                     configure_logging=False)
        except (ConnectionError, ValueError, RuntimeError) as e:
            raise ExecutorInputError(f"--executor ray --address {address}: {str(e).splitlines()[0]}") from e
        self._task = ray.remote(max_retries=0)(_run_process)

    def run(self, argv: list[str], resources: Resources) -> tuple[int, str]:
        ref = self._task.options(num_cpus=resources.cpus, num_gpus=resources.gpus).remote(
            argv, os.getcwd(), dict(os.environ))
        return self.ray.get(ref)

    def describe(self) -> dict:
        res = self.ray.cluster_resources()
        return {"executor": "ray", "address": self.address or "local instance", "ray_version": self.ray.__version__,
                "cluster_cpus": res.get("CPU", 0.0), "cluster_gpus": res.get("GPU", 0.0),
                "nodes": len(self.ray.nodes())}

    def close(self) -> None:
        self.ray.shutdown()


def make_executor(name: str, address: str | None = None):
    if name == "local":
        if address is not None:
            raise ExecutorInputError("--address is for --executor ray")
        return LocalExecutor()
    if name == "ray":
        return RayExecutor(address)
    raise ExecutorInputError(f"--executor {name!r}: local or ray")
