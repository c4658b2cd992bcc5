"""Reference numbers of the paper (Azad & Herber), for comparison in reports only.

These values are never used in a computation; studies compute their results and the
report puts these beside them with the difference.
"""

from __future__ import annotations

__all__ = ["PAPER"]

PAPER: dict[str, dict[str, float | str]] = {
    "ccd": {"objective": 0.301, "mu_k": 3.326, "time_s": 1.59, "t_switch": 0.727},
    "olmc-se-mcs": {"objective": 0.304, "mu_k": 2.697, "time_s": 5454.0, "t_switch": 0.707},
    "olmc-se-gpc": {"objective": 0.302, "mu_k": 2.537, "time_s": 785.0, "t_switch": 0.716},
    "msc-wcr": {"objective": 0.24, "mu_k": 3.11, "time_s": 377.9},
    "olmc-wcr": {"objective": 0.156, "mu_k": 5.8, "k": 6.4, "time_s": 18.5, "t_switch": 0.75},
    "machine": "AMD 3900X 12-core desktop, MATLAB R2021b (DTQP, fmincon)",
}
