"""Reference numbers of the paper (Azad & Herber), for comparison in reports only.

These values are never used in a computation; studies compute their results and the
report puts these beside them with the difference.
"""

from __future__ import annotations

from typing import Any

__all__ = ["PAPER"]

PAPER: dict[str, Any] = {
    "ccd": {"objective": 0.301, "mu_k": 3.326, "time_s": 1.59, "t_switch": 0.727},
    "olmc-se-mcs": {"objective": 0.304, "mu_k": 2.697, "time_s": 5454.0, "t_switch": 0.707},
    "olmc-se-gpc": {"objective": 0.302, "mu_k": 2.537, "time_s": 785.0, "t_switch": 0.716},
    "msc-wcr": {"objective": 0.24, "mu_k": 3.11, "time_s": 377.9},
    "olmc-wcr": {"objective": 0.156, "mu_k": 5.8, "k": 6.4, "time_s": 18.5, "t_switch": 0.75},
    "machine": "AMD 3900X 12-core desktop, MATLAB R2021b (DTQP, fmincon)",
    # Table "Mean and standard deviation of the performance of various closed-loop systems"
    "closed-loop": [  # type: ignore[dict-item]
        {
            "system": "DET-SYS",
            "samples": "stochastic",
            "mean": 0.293,
            "std": 0.0095,
            "t_settle": 1.091,
        },
        {"system": "DET-SYS", "samples": "crisp", "mean": 0.286, "std": 0.0155, "t_settle": 1.076},
        {
            "system": "SE-SYS-10",
            "samples": "stochastic",
            "mean": 0.257,
            "std": 0.0080,
            "t_settle": 1.066,
        },
        {
            "system": "SE-SYS-50",
            "samples": "stochastic",
            "mean": 0.292,
            "std": 0.0073,
            "t_settle": 1.096,
        },
        {
            "system": "SE-SYS-90",
            "samples": "stochastic",
            "mean": 0.335,
            "std": 0.0082,
            "t_settle": 1.131,
        },
        {
            "system": "SE-SYS-100",
            "samples": "stochastic",
            "mean": 0.357,
            "std": 0.0236,
            "t_settle": 3.128,
        },
        {"system": "WCR-SYS", "samples": "crisp", "mean": 0.158, "std": 0.0025, "t_settle": 1.000},
    ],
}
