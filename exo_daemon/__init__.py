"""exo-daemon: adaptive terrain control for lower-limb exoskeletons (GVFs over SKC → int8 Latent-GVF policy).

Data flow, one package per stage: ``canbus`` (CAN frames) → ``sample_set`` → ``state`` → ``features``
(SKC) → ``gvf`` (TOTD) → ``policy`` (nets, CLEAR learner, int8) → decision → ``zenoh_link``.
``pipeline`` joins the pure stages into one tick.
"""

import os as _os

# BLAS threads fight the control loop for the two cores (a 2-thread rank-1 update stalls for
# milliseconds when the other core is busy): one thread, unless the operator says otherwise.
# This must happen before NumPy is first imported to take effect.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
_os.environ.setdefault("OMP_NUM_THREADS", "1")
_os.environ.setdefault("MKL_NUM_THREADS", "1")
# NumPy advises the kernel to back arrays of 4 MB and more with transparent huge pages. Faulting those
# in cost training and evaluation about 40 % of their CPU time in the kernel on the virtual machines
# measured (docs/method.md §10), and huge-page compaction is a latency risk for the loop: off, unless
# the operator says otherwise. Results do not depend on it.
_os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

__version__ = "0.1.0"
