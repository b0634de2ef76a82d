"""Imported by the benchmarks before anything that loads NumPy or OpenCV (run as ``python
benchmarks/NAME.py``, so this folder is on ``sys.path``): one BLAS / OpenMP thread, so that a
timing does not depend on the machine's cores and other processes, and a result is the same on
every machine."""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
