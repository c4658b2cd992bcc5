r"""Rounding-level perturbations of a reproduction: the outer scan offset and inner tolerances.

A reproduced optimum is only worth its printed digits if it survives what differs between
machines — BLAS rounding, a solver's stopping point, where a scan's grid happens to fall.
``uccd reproduce --scan-offset 0.5 --tolerance-scale 10`` re-runs a study with

* every outer scan shifted by ``scan_offset`` of its step (:func:`uccd.outer.maximize_scalar`);
* the inner solvers' tolerances scaled by ``tolerance_scale``: PIQP's ``eps_abs`` and
  ``eps_rel`` (the MSC closed loops, the OLMC inner LPs, the OLSC and robust-horizon open
  loops) and msmpc's certificate tolerance ``feasibility_tol``.  The OLMC-SE inner LPs are
  solved in closed form (exact, no tolerance) and the CCD optimum by Brent on a closed form;
  those studies are perturbed through their scans only.

The perturbation travels in two environment variables (:data:`ENV_SCAN_OFFSET`,
:data:`ENV_TOLERANCE_SCALE`) so that worker processes see it; every study records it in its
settings.  ``benchmarks/reproduction_stability.py`` runs the whole reproduction under each
perturbation and compares the reports (docs/reproduction_stability.md).
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import msmpc

__all__ = [
    "ENV_SCAN_OFFSET",
    "ENV_TOLERANCE_SCALE",
    "Perturbation",
    "applied",
    "current",
]

ENV_SCAN_OFFSET = "UCCD_SCAN_OFFSET"
ENV_TOLERANCE_SCALE = "UCCD_TOLERANCE_SCALE"

#: PIQP's own default tolerances (piqp.SparseSolver().settings), scaled by the perturbation.
PIQP_EPS_ABS, PIQP_EPS_REL = 1e-8, 1e-9


@dataclass(frozen=True)
class Perturbation:
    """A scan offset in [0, 1) of a scan step and a factor in [1e-3, 1e3] on inner tolerances."""

    scan_offset: float = 0.0
    tolerance_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.scan_offset, (int, float)) and 0.0 <= self.scan_offset < 1.0):
            raise msmpc.ValidationError(
                f"scan_offset must be a number in [0, 1) (a fraction of the scan step), "
                f"got {self.scan_offset!r}"
            )
        scale = self.tolerance_scale
        if not (isinstance(scale, (int, float)) and math.isfinite(scale)
                and 1e-3 <= scale <= 1e3):  # fmt: skip
            raise msmpc.ValidationError(
                f"tolerance_scale must be a number in [1e-3, 1e3], got {scale!r}"
            )

    @property
    def is_default(self) -> bool:
        """Whether nothing is perturbed."""
        return self.scan_offset == 0.0 and self.tolerance_scale == 1.0

    @property
    def piqp_options(self) -> dict[str, float]:
        """PIQP settings of the scaled tolerances (empty when unscaled: PIQP's defaults)."""
        if self.tolerance_scale == 1.0:
            return {}
        return {
            "eps_abs": PIQP_EPS_ABS * self.tolerance_scale,
            "eps_rel": PIQP_EPS_REL * self.tolerance_scale,
        }

    @property
    def feasibility_tol(self) -> float:
        """The certificate's tolerance, scaled (kept below 1)."""
        from msmpc.qp.certificate import FEASIBILITY_TOL

        return min(FEASIBILITY_TOL * self.tolerance_scale, 0.1)

    def as_settings(self) -> dict[str, Any]:
        """Return the perturbation as recorded in a study's settings."""
        return {"scan_offset": self.scan_offset, "tolerance_scale": self.tolerance_scale}


def _number(name: str, default: float) -> float:
    text = os.environ.get(name)
    if text is None or not text.strip():
        return default
    try:
        return float(text)
    except ValueError:
        raise msmpc.ValidationError(f"{name} must be a number, got {text!r}") from None


def current() -> Perturbation:
    """Return the perturbation in force (from the environment; the default when unset)."""
    return Perturbation(_number(ENV_SCAN_OFFSET, 0.0), _number(ENV_TOLERANCE_SCALE, 1.0))


@contextlib.contextmanager
def applied(perturbation: Perturbation) -> Iterator[Perturbation]:
    """Put ``perturbation`` in force (for this process and the workers it starts)."""
    if not isinstance(perturbation, Perturbation):
        raise msmpc.ValidationError(
            f"perturbation must be a Perturbation, got {type(perturbation).__name__}"
        )
    names = (ENV_SCAN_OFFSET, ENV_TOLERANCE_SCALE)
    saved = {n: os.environ.get(n) for n in names}
    os.environ[ENV_SCAN_OFFSET] = repr(float(perturbation.scan_offset))
    os.environ[ENV_TOLERANCE_SCALE] = repr(float(perturbation.tolerance_scale))
    try:
        yield perturbation
    finally:
        for n, v in saved.items():
            if v is None:
                os.environ.pop(n, None)
            else:
                os.environ[n] = v
