"""One thread per numerical library: the networks and circuits here are too small to share.

numpy's OpenBLAS starts with one thread per core and splits even a [10, 64] x [64, 64] complex
product between them. On a machine whose cores are busy (two runs of a comparison, or anything
else) its threads wait for each other: the planner's exact distribution for 10 agents took
8.84 ms per call with numpy's default 2 threads beside a 2-job comparison on this 2-core
machine, and 0.167 ms with 1 (the same values); a 4-episode paper-preset run spent 23.5 s in
its episodes instead of 15.4 s. ``OMP_NUM_THREADS`` does not help once numpy is imported, so
the limits are set at run time with threadpoolctl (scikit-learn's tool for the same problem),
for every BLAS and OpenMP runtime loaded (numpy's and scipy's OpenBLAS, torch's and Aer's
OpenMP), and torch's own intra-op pool is set to one thread.
"""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_limits


def limit_threads() -> None:
    """Set every loaded BLAS/OpenMP runtime and torch's intra-op pool to one thread.

    Process-wide and lasting. Runtimes loaded later are not affected, so it is called once the
    simulators are loaded: by :func:`qnm_hw.runs.driver.make_algorithm`, after the build,
    which every run, evaluation and comparison worker goes through.
    """
    threadpool_limits(limits=1)
    # Measured here: a [32, 128] log1p took 116 us with 2 torch threads and 11 us with 1.
    torch.set_num_threads(1)
