# Helpers for every rule: the config is validated here first; no rules are defined in this file.
import json
import os

from snakemake.utils import validate


validate(config, workflow.source_path("../schemas/config.schema.yaml"))

# numpy/scipy single-threaded inside each job (multithreaded BLAS is erratic on small VMs);
# Snakemake runs jobs side by side instead. pyvista renders off-screen through EGL.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

TRAIN_IDENTITIES = list(config["synth"]["identities"]["train"])
HELDOUT_IDENTITIES = list(config["synth"]["identities"]["heldout"])
IDENTITIES = TRAIN_IDENTITIES + HELDOUT_IDENTITIES


wildcard_constraints:
    identity="|".join(IDENTITIES) if IDENTITIES else "[^/]+",


def stage_json(stage):
    """A stage's config section as one JSON string: changing it reruns exactly that stage and what follows."""
    return json.dumps(config.get(stage, {}), sort_keys=True, separators=(",", ":"))
