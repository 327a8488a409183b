"""The applications on top: the daemon, the CLI (`graspd`, `graspctl`), evaluation, benchmarks."""

import os

# Every graspd process shares two cores with the others (perception, planning workers, the
# simulator). Multi-threaded OpenBLAS spins its threads on small matrix products and stalled a
# 77k x 3 @ 3 x 3 product from 1.5 ms to 30 ms under that load: one BLAS thread per process.
# It must be set before numpy loads, which is why it lives here, the first module imported.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
