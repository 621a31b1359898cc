"""Another CPU's kernels on this machine, by environment variables.

Floating-point results move in their last bits from one CPU to another
because the libraries pick kernels by the CPU they run on: OpenBLAS its
gemv/gemm kernels, numpy its SIMD loops (exp, log, sin, cos, arctan2, ...),
numba the instructions LLVM may use for the host, torch its vectorized
kernels and its thread count. Each of them can be told to pick the
conservative kernels instead, which is what a run under ``emulated_cpu()``
does: it stands for "another computer" in CI, where there is one machine.

Run as a script, it prints the assignments for a shell:
``env $(python tests/golden/emulation.py) python -m pytest ...``.
"""

from __future__ import annotations

import os
import platform


def _numpy_dispatched() -> list[str]:
    """numpy's dispatched SIMD targets found on this CPU (beyond its baseline)."""
    try:
        from numpy._core._multiarray_umath import (  # type: ignore[attr-defined]
            __cpu_dispatch__,
            __cpu_features__,
        )
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import (  # type: ignore[attr-defined,no-redef]
            __cpu_dispatch__,
            __cpu_features__,
        )
    return [name for name in __cpu_dispatch__ if __cpu_features__.get(name)]


def emulated_cpu() -> dict[str, str]:
    """The environment variables that make this machine compute as a plainer CPU.

    - ``NPY_DISABLE_CPU_FEATURES``: every SIMD target numpy dispatches to on
      this CPU, so its baseline loops run (on an AVX-512 Xeon, numpy's
      float64 ``sin``/``cos``/``exp`` come from SVML; on an AVX2 AMD from
      other loops again);
    - ``NUMBA_CPU_NAME=generic``: numba compiles for a generic CPU of the
      architecture, not for the host's instruction set;
    - ``ATEN_CPU_CAPABILITY=default``: torch's non-vectorized kernels;
    - ``OMP_NUM_THREADS=1``: one thread (sums split differently);
    - ``MKL_CBWR=COMPATIBLE`` (x86-64): MKL's SSE2 code path, the one torch's
      matmul takes on any x86-64 CPU that way (measured here: the PPO
      policy's actions move by up to 1e-7);
    - ``GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA,-AVX`` (x86-64 Linux):
      glibc's libm picks its SSE2 ``exp``/``sin``/``atan2``/... variants, not
      its FMA ones (what numba's compiled kernels call);
    - ``OPENBLAS_CORETYPE``: OpenBLAS's most conservative kernels
      (``Prescott`` on x86-64, ``ARMV8`` on arm64), only where the variable
      is not set already: some machines set it because other kernels are
      wrong on them, and that setting is kept.
    """
    machine = platform.machine().lower()
    env = {
        "NUMBA_CPU_NAME": "generic",
        "ATEN_CPU_CAPABILITY": "default",
        "OMP_NUM_THREADS": "1",
    }
    dispatched = _numpy_dispatched()
    if dispatched:
        env["NPY_DISABLE_CPU_FEATURES"] = ",".join(dispatched)
    x86 = machine in ("x86_64", "amd64")
    if "OPENBLAS_CORETYPE" not in os.environ:
        if x86:
            env["OPENBLAS_CORETYPE"] = "Prescott"
        elif machine in ("aarch64", "arm64"):
            env["OPENBLAS_CORETYPE"] = "ARMV8"
    if x86:
        env["MKL_CBWR"] = "COMPATIBLE"
        if platform.system() == "Linux":
            masks = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX"
            given = os.environ.get("GLIBC_TUNABLES")
            env["GLIBC_TUNABLES"] = f"{given}:{masks}" if given else masks
    return env


if __name__ == "__main__":
    print(" ".join(f"{key}={value}" for key, value in emulated_cpu().items()))
