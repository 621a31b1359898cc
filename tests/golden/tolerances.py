"""The golden comparison's tolerances, and the measurements they come from.

Element-wise ``|now - recorded| <= atol + rtol * |recorded|`` (angles
modulo ``2 pi`` with ``atol + rtol * pi``). Measured on one AMD EPYC (AVX2,
no AVX-512) between the native kernels and each emulated CPU of
``golden/emulation.py``, over all 65 cases (``max |d| / (1 + |x|)``):

=====================================  ==================  =========================
kernels changed                        cases that moved    largest difference
=====================================  ==================  =========================
OpenBLAS ``Prescott`` (path's gemv)    55 of 65            2.4e-12 (desired pose);
                                                           a bearing wrapped by 2 pi
glibc libm without FMA/AVX2            most                1.3e-16
MKL ``COMPATIBLE`` (torch's matmul)    the ``ppo`` cases   6.9e-8 (actions), 2.4e-8
                                                           (observations), 7.5e-10
                                                           (cost), 8.3e-11 (reward)
numba ``generic``, numpy baseline,     none                0
ATen ``default``, one OpenMP thread
=====================================  ==================  =========================

The observations are float32: where another machine's state differs by
1e-12, one of them can round to the neighbouring float32 (a relative step
of 6e-8), and the policy's action then moves by ~1e-8. So the tolerances
sit well above both: 1e-6 relative for the float64 policies (16x one
float32 step, 4e5x the BLAS difference), ten times that for the float32
network policies (14x the MKL difference); rewards and costs, three to four
orders of magnitude smaller than the poses, get their own ``atol``. A
refactor that changes one published number by more than that fails.
"""

from __future__ import annotations

from collections.abc import Callable

from .store import Tolerance

FLOAT64_POLICY = Tolerance(atol=1e-7, rtol=1e-6)
"""Cases driven by the float64 baselines, random actions, the batched env."""

FLOAT32_NETWORK = Tolerance(atol=1e-6, rtol=1e-5)
"""Cases driven by a float32 network (torch, MKL or OpenBLAS matmul)."""

SMALL_FIELDS = {"reward": 1e-3, "info.cost": 1e-2}
"""Fields much smaller than a pose: their ``atol`` is scaled by this factor."""

NETWORK_POLICIES = ("ppo",)
"""Policy names (as in the case names) that are float32 networks."""


def tolerance_for(case: str) -> Callable[[str], Tolerance]:
    """``field -> Tolerance`` for the golden case named ``case``."""
    parts = case.split("/")
    base = (
        FLOAT32_NETWORK if any(p in NETWORK_POLICIES for p in parts) else FLOAT64_POLICY
    )

    def of(field: str) -> Tolerance:
        scale = SMALL_FIELDS.get(field, 1.0)
        return Tolerance(atol=base.atol * scale, rtol=base.rtol)

    return of


def described() -> dict[str, object]:
    """The tolerances as stored beside the recordings (for a reader of the file)."""
    return {
        "float64_policy": vars(FLOAT64_POLICY),
        "float32_network": vars(FLOAT32_NETWORK),
        "small_fields_atol_scale": SMALL_FIELDS,
        "network_policies": list(NETWORK_POLICIES),
    }
