"""Cutting-surface-aware model-based reinforcement learning for robotic grinding.

A reference implementation of Hachimine, Morimoto and Matsubara, "Learning to Shape by
Grinding: Cutting-surface-aware Model-based Reinforcement Learning" (IEEE RA-L).

Folders follow the paper: ``geometry`` (GCM, Chamfer, over-cut), ``models`` (CSDM, CSAM),
``planning`` (MPC cost and optimizers), ``algorithms`` (the MBRL loop and the comparison
methods), ``sim`` (the virtual grinding cell), ``objects`` (CAD and sampling), ``io``
(files), ``stages`` (the DVC stages behind the ``grind`` CLI) and ``viz`` (pictures).
"""

import os as _os

# numba's parallel kernels: its own workqueue first (measured faster here than OpenMP, which
# contends with torch's OpenMP pool; we never call kernels from several threads at once), and
# TBB last, since numba skips an old TBB with a warning on every run.
_os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "workqueue omp tbb")

__version__ = "0.1.0"
