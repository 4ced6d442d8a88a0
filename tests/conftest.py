"""Shared test configuration."""

from __future__ import annotations

import os

# Small dense matrices: multi-threaded BLAS only adds contention on the 2-core CI machine.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
