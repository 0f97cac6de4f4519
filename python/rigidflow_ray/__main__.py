"""``python -m rigidflow_ray`` is the ``rigidflow-ray`` command."""

import sys

from rigidflow_ray.cli import main

sys.exit(main())
