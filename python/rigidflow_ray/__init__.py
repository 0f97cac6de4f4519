"""rigidflow-ray: `rigidflow process` over a fleet's MCAP logs, one Ray task per log.

Modules, one job each:

* :mod:`rigidflow_ray.cli` — the ``rigidflow-ray`` command line (argparse);
* :mod:`rigidflow_ray.discover` — input globbing (local paths, ``s3://``) and output naming;
* :mod:`rigidflow_ray.storage` — fsspec access, node scratch space, atomic publishing;
* :mod:`rigidflow_ray.provenance` — the output's provenance record, the sidecar, the skip test;
* :mod:`rigidflow_ray.task` — the Ray task that runs ``rigidflow`` on one log on a node;
* :mod:`rigidflow_ray.runner` — connects to Ray, submits the tasks, collects the results;
* :mod:`rigidflow_ray.progress` — progress lines on stderr as logs finish;
* :mod:`rigidflow_ray.report` — the per-log report (JSON, CSV) and the exit code.
"""

__version__ = "0.1.0"


class UserError(Exception):
    """A mistake in the command line or the environment, reported as one line, no traceback.

    ``code`` is the process exit code: 2 for bad arguments, 1 for everything else.
    """

    def __init__(self, message: str, code: int = 1) -> None:
        super().__init__(message)
        self.code = code
