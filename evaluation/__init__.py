"""Anthropose evaluation harness: synthetic trials rendered headless with Blender (the add-on's own rig code),
estimated with every method side by side, scored, and published as ``reports/<config>/``.

Run: ``python -m evaluation run render_configs/default.toml``.
"""

import os as _os

# Trials run in parallel processes; one BLAS thread each avoids oversubscribing the cores.
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_v, "1")
