r"""Closed-loop investigations: tracking controllers built from the open-loop designs.

The law of the paper (section 5.4), with :math:`K_p = 0`, :math:`K_d = 10^6`:

.. math::
    u = \operatorname{sat}_{[-1,1]}\big(u_{ref}(t) + K_d(\xi_{2,ref}(t) - \xi_2)\big),\ t \le 1;
    \qquad u = \operatorname{sat}\big(k\,\xi_1 - K_d\,\xi_2\big),\ t > 1 \ (\text{hold } \xi_1),

on the SASA plant of every sample, simulated to :math:`t = 5` s.  The loop is very stiff
(closed-loop rate :math:`K_d/J \approx 10^6\,s^{-1}`), so :func:`simulate_tracking` integrates
all samples at once with BDF2 (L-stable, second order) whose implicit step is solved
*exactly*: the saturated law is piecewise linear and monotone in the new state, so each step
has one consistent regime among "unsaturated", :math:`u = +1`, :math:`u = -1`.  The tests
compare it with :func:`scipy.integrate.solve_ivp` (Radau, tight tolerances) on single samples.
The hold law uses each plant's own stiffness k (perfect knowledge, as in the paper's code).

Settling time: the last time at which :math:`|\xi_2(t)|` exceeds ``band`` times its maximum
over the run (:func:`msmpc.experiments.settling_time`); the paper's text says a ±0.02 % band,
its code 2 % — both are reported.

The investigations run on msmpc's simulation campaigns: :class:`TrackingSimulator` is the
vectorised simulator, :func:`tracking_campaign` is one system's campaign over its samples, and
:func:`run_systems` runs all systems' campaigns in one pass of
:func:`msmpc.experiments.run_simulation_campaigns` (batches on any executor, results in input
order, failed batches kept and counted), summarising each as it completes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

import msmpc
from msmpc._validation import check_options
from msmpc.experiments.simulations import (
    SimulationCampaign,
    SimulationCampaignResult,
    run_simulation_campaigns,
    settling_time,
)

__all__ = [
    "CLOSED_LOOP_SAMPLINGS",
    "SIMULATOR_OPTIONS",
    "ClosedLoopStats",
    "Reference",
    "TrackingSimulator",
    "closed_loop_stats",
    "plant_samples",
    "run_systems",
    "settling_time",
    "simulate_tracking",
    "system_stats",
    "tracking_campaign",
    "tracking_stats",
]

K_D = 1e6

#: Keyword options of :func:`simulate_tracking` a tracking campaign passes on.
SIMULATOR_OPTIONS = ("t_end", "dt", "k_d", "u_max", "t_hold", "record_every")


@dataclass(frozen=True, eq=False)
class Reference:
    """Reference trajectories on a time grid (linearly interpolated between points)."""

    t: np.ndarray
    u: np.ndarray
    xi2: np.ndarray

    def at(self, t: float) -> tuple[float, float]:
        r""":math:`(u_{ref}(t), \xi_{2,ref}(t))`; zero after the last grid point."""
        if t > self.t[-1]:
            return 0.0, 0.0
        return float(np.interp(t, self.t, self.u)), float(np.interp(t, self.t, self.xi2))


def simulate_tracking(
    ref: Reference,
    k: Any,
    J: Any,
    xi20: Any,
    *,
    t_end: float = 5.0,
    dt: float = 2e-4,
    k_d: float = K_D,
    u_max: float = 1.0,
    t_hold: float = 1.0,
    record_every: int = 50,
    xi10: Any = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Simulate the tracking loop for many samples at once (BDF2, exact implicit step).

    Parameters
    ----------
    ref : Reference
        Control and velocity references for t <= t_hold.
    k, J, xi20 : array_like, shape (n,)
        Plant stiffness, inertia ratio and initial velocity of every sample (J > 0).
    t_end, dt : float
        Final time and step (> 0).
    k_d, u_max, t_hold : float
        Derivative gain, control bound, and the time after which the hold law acts.
    record_every : int
        Store every ``record_every``-th step.
    xi10 : array_like, shape () or (n,)
        Initial deflection (the paper's runs start at 0).

    Returns
    -------
    t : ndarray, shape (m,)
    x : ndarray, shape (m, n, 2)
    """
    k, J, xi20 = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (k, J, xi20))
    if not (k.shape == J.shape == xi20.shape) or k.ndim != 1:
        raise msmpc.ShapeError(
            f"k, J, xi20 must be 1-D of one length, got {k.shape}, {J.shape}, {xi20.shape}"
        )
    xi10 = np.asarray(xi10, dtype=float)
    if xi10.ndim > 1 or xi10.size not in (1, k.size):
        raise msmpc.ShapeError(f"xi10 must be a number or have shape {k.shape}, got {xi10.shape}")
    x1 = np.broadcast_to(xi10, k.shape).copy()
    if np.any(J <= 0) or not np.all(np.isfinite(np.concatenate([k, J, xi20, x1]))):
        raise msmpc.ValidationError("samples need finite k, xi10, xi20 and J > 0")
    if not (dt > 0 and t_end > 0):
        raise msmpc.ValidationError(f"dt and t_end must be > 0, got dt={dt}, t_end={t_end}")
    n_steps = round(t_end / dt)
    g0_track = _reference_terms(ref, np.arange(1, n_steps + 1) * dt, t_hold, k_d)
    x2 = xi20.copy()
    p1, p2 = x1.copy(), x2.copy()  # previous step for BDF2
    out_t, out_x = [0.0], [np.stack([x1, x2], axis=-1)]
    coeffs = None
    a1, a2, n1, n2, u, buf = (np.empty_like(k) for _ in range(6))
    for step in range(1, n_steps + 1):
        t = step * dt
        if step == 1:  # implicit Euler start: y+ = y + c f(y+), c = dt
            a1[:], a2[:], c = x1, x2, dt
        else:  # BDF2: y+ = 4/3 y - 1/3 y- + c f(y+), c = 2/3 dt
            _bdf_history(x1, p1, a1)
            _bdf_history(x2, p2, a2)
            c = 2.0 * dt / 3.0
        hold = t > t_hold
        if coeffs is None or coeffs[0] != (c, hold):
            coeffs = ((c, hold), *_bdf_coefficients(c, k, J, k_d, u_max, hold))
        g0 = 0.0 if hold else g0_track[step - 1]
        _implicit_step(a1, a2, c, g0, hold, coeffs[1:], k_d, u_max, (n1, n2, u, buf))
        # n1, n2 hold the new state; the oldest buffers become the next step's outputs
        p1, p2, x1, x2, n1, n2 = x1, x2, n1, n2, p1, p2
        if step % record_every == 0 or step == n_steps:
            out_t.append(t)
            out_x.append(np.stack([x1, x2], axis=-1))
    return np.array(out_t), np.array(out_x)


def _reference_terms(ref: Reference, times: np.ndarray, t_hold: float, k_d: float) -> list:
    r""":math:`g_0 = u_{ref}(t) + K_d\,\xi_{2,ref}(t)` for the steps of the tracking phase.

    The numbers :meth:`Reference.at` gives step by step (``np.interp`` is elementwise; zero
    past the reference grid), as Python floats.
    """
    tracking = times[times <= t_hold]
    ur = np.interp(tracking, ref.t, ref.u)
    vr = np.interp(tracking, ref.t, ref.xi2)
    beyond = tracking > ref.t[-1]
    ur[beyond], vr[beyond] = 0.0, 0.0
    return [float(a) + k_d * float(b) for a, b in zip(ur, vr, strict=True)]


def _bdf_history(x: np.ndarray, prev: np.ndarray, out: np.ndarray) -> None:
    """``out = (4 x - prev) / 3`` in place (the BDF2 history term)."""
    np.multiply(x, 4.0, out=out)
    out -= prev
    out /= 3.0


def _implicit_step(a1, a2, c, g0, hold, coeffs, k_d, u_max, buffers) -> None:
    r"""Write the exact implicit step into ``buffers[0:2]`` (module doc; in place).

    The expressions of :func:`_bdf_coefficients` evaluated in the same order; terms that
    are exactly zero — the reference :math:`g_0` in the hold phase, :math:`g_1` before it —
    are skipped (adding or multiplying by them changes no number).
    """
    c_j, free_a1, inv_free, inv_sat, sat_shift, g1, c_j_k = coeffs
    n1, n2, u, buf = buffers
    # unsaturated x2+ = (a2 + c_j g0 + free_a1 a1) inv_free
    if g0 != 0.0:
        np.multiply(c_j, g0, out=n2)
        n2 += a2
    else:
        n2[:] = a2
    np.multiply(free_a1, a1, out=buf)
    n2 += buf
    n2 *= inv_free
    # u = g0 + g1 (a1 + c x2+) - k_d x2+
    if hold:
        np.multiply(n2, c, out=u)
        u += a1
        u *= g1
    else:
        u.fill(g0)
    np.multiply(n2, k_d, out=buf)
    u -= buf
    # saturated x2+ = (a2 - c_j k a1) inv_sat -+ shift where |u| > u_max
    np.multiply(c_j_k, a1, out=buf)
    np.subtract(a2, buf, out=buf)
    buf *= inv_sat
    low, high = u < -u_max, u > u_max
    n2[low] = buf[low] - sat_shift[low]
    n2[high] = buf[high] + sat_shift[high]
    # x1+ = a1 + c x2+
    np.multiply(n2, c, out=n1)
    n1 += a1


def _bdf_coefficients(c, k, J, k_d, u_max, hold):
    r"""Per-sample constants of one implicit step with coefficient ``c`` (module doc).

    With :math:`u = g_0 + g_1 x_1^+ - K_d x_2^+` (:math:`g_1 = k` in the hold phase, else
    0) and :math:`x_1^+ = a_1 + c\,x_2^+`, the unsaturated step is
    :math:`x_2^+ = (a_2 + \tfrac{c}{J} g_0 + \tfrac{c}{J}(g_1 - k) a_1) / (1 + \tfrac{c^2}{J}(k -
    g_1) + \tfrac{c}{J} K_d)` and a saturated one
    :math:`x_2^+ = (a_2 - \tfrac{c}{J} k a_1 \pm \tfrac{c}{J} u_{max}) / (1 + \tfrac{c^2}{J} k)`.
    Returns ``c/J``, the :math:`a_1` factor, both inverse denominators, the saturation
    shift, :math:`g_1` and :math:`\tfrac{c}{J} k`.
    """
    g1 = k if hold else np.zeros_like(k)
    c_j = c / J
    inv_free = 1.0 / (1.0 + c * c_j * (k - g1) + c_j * k_d)
    inv_sat = 1.0 / (1.0 + c * c_j * k)
    return c_j, c_j * (g1 - k), inv_free, inv_sat, c_j * u_max * inv_sat, g1, c_j * k


@dataclass(frozen=True)
class TrackingSimulator:
    r"""The vectorised simulator of :func:`simulate_tracking` for msmpc's simulation campaigns.

    ``simulator(parameters, x0s)`` with ``parameters`` columns :math:`(k, J)` and ``x0s``
    columns :math:`(\xi_1, \xi_2)` at t = 0 returns ``(t, x)``, ``x`` of shape
    (plants, records, 2) (:func:`msmpc.experiments.run_simulations`); every sample is
    integrated independently of the others (elementwise), so batching changes no number.
    ``options`` are :func:`simulate_tracking`'s keyword arguments (``dt``, ``t_end``, ...).
    """

    ref: Reference
    options: tuple = ()

    def __call__(self, parameters: np.ndarray, x0s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Simulate one batch; see the class docstring."""
        if parameters.shape[1] != 2 or x0s.shape[1] != 2:
            raise msmpc.ShapeError(
                f"TrackingSimulator needs parameters (b, 2) = (k, J) and x0s (b, 2), got "
                f"{parameters.shape} and {x0s.shape}"
            )
        t, x = simulate_tracking(
            self.ref, parameters[:, 0], parameters[:, 1], x0s[:, 1], xi10=x0s[:, 0],
            **dict(self.options),
        )  # fmt: skip
        return t, x.transpose(1, 0, 2)


@dataclass(frozen=True, eq=False)
class ClosedLoopStats:
    """Statistics of one closed-loop system over its samples (``failed``: unfinished ones)."""

    system: str
    samples: str
    n: int
    mean: float
    std: float
    t_settle: float
    t_settle_paper_band: float
    percentiles_t: np.ndarray
    percentiles_x1: np.ndarray
    final: np.ndarray
    failed: int = 0

    def as_row(self) -> dict[str, Any]:
        """JSON row of the closed-loop table."""
        return {
            "system": self.system,
            "samples": self.samples,
            "n": self.n,
            "mean": self.mean,
            "std": self.std,
            "t_settle": self.t_settle,
            "t_settle_band_0.02pct": self.t_settle_paper_band,
            "failed": self.failed,
        }


def closed_loop_stats(
    system: str,
    samples: str,
    ref: Reference,
    k,
    J,
    xi20,
    *,
    executor: Any = None,
    batch_size: int | None = None,
    seed: int | None = None,
    **sim: Any,
) -> ClosedLoopStats:
    """Simulate ``ref``'s tracking loop on the samples and summarise ξ1(5) and settling.

    One simulation campaign (:func:`tracking_campaign`; ``sim``: the simulator's options) on
    ``executor`` in batches of ``batch_size``; statistics over the finished samples.
    """
    campaign = tracking_campaign(
        system, samples, ref, k, J, xi20, seed=seed, batch_size=batch_size, **sim
    )
    return run_simulation_campaigns([campaign], executor=executor, reduce=system_stats)[0]


def tracking_campaign(
    system: str,
    samples: str,
    ref: Reference,
    k,
    J,
    xi20,
    *,
    seed: int | None = None,
    batch_size: int | None = None,
    **sim: Any,
) -> SimulationCampaign:
    r"""Return the :class:`~msmpc.experiments.SimulationCampaign` of one closed-loop system.

    :class:`TrackingSimulator` (options ``sim``) on the plants ``(k, J)`` from
    :math:`(\xi_1, \xi_2) = (0, \xi_{2,0})`, in batches of ``batch_size`` (default: one
    per worker); ``system`` and ``samples`` label its settings.
    """
    check_options("tracking_campaign", sim, SIMULATOR_OPTIONS)
    k, J, xi20 = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (k, J, xi20))
    if not (k.shape == J.shape == xi20.shape) or k.ndim != 1:
        raise msmpc.ShapeError(
            f"k, J, xi20 must be 1-D of one length, got {k.shape}, {J.shape}, {xi20.shape}"
        )
    return SimulationCampaign(
        TrackingSimulator(ref, tuple(sorted(sim.items()))), np.column_stack([k, J]),
        np.column_stack([np.zeros_like(xi20), xi20]), seed=seed,
        settings={"system": system, "samples": samples}, batch_size=batch_size,
    )  # fmt: skip


def system_stats(campaign: SimulationCampaignResult) -> ClosedLoopStats:
    """Return :func:`tracking_stats` of a campaign labelled by :func:`tracking_campaign`.

    The ``reduce`` of the study's campaigns; a campaign Ctrl-C interrupted stops the whole
    investigation (``KeyboardInterrupt``).
    """
    if "interrupted" in campaign.status:
        raise KeyboardInterrupt
    return tracking_stats(campaign.settings["system"], campaign.settings["samples"], campaign)


def tracking_stats(
    system: str, samples: str, campaign: SimulationCampaignResult
) -> ClosedLoopStats:
    """Summarise a tracking campaign: ξ1 at the end, settling of ξ2, ξ1 percentile bands."""
    ok = campaign.ok
    final = campaign.final[ok, 0]

    def mean_settling(band: float) -> float:
        return float(np.mean(campaign.settling_time(band, state=1)[ok])) if ok.any() else np.nan

    return ClosedLoopStats(
        system,
        samples,
        campaign.n,
        float(final.mean()) if final.size else float("nan"),
        float(final.std(ddof=1)) if final.size > 1 else float("nan"),
        mean_settling(0.02),
        mean_settling(0.0002),
        campaign.t,
        campaign.percentiles([10, 50, 90], state=0) if ok.any() else np.empty((3, 0)),
        final,
        int((~ok).sum()),
    )


CLOSED_LOOP_SAMPLINGS = ("independent", "paper-correlated")


def plant_samples(
    mu_k: float, kind: str, sampling: str, n: int, seed: int, unc: Any
) -> tuple[np.ndarray, ...]:
    """(k, J, ξ2,0) samples: ``kind`` "stochastic" (Gaussian) or "crisp" (uniform in μ ± k_s σ).

    ``sampling="paper-correlated"`` drives the three inputs with one stream (as the paper's
    code does); ``"independent"`` (default) draws them independently.  Seeded.
    """
    if kind not in ("stochastic", "crisp") or sampling not in CLOSED_LOOP_SAMPLINGS:
        raise msmpc.ValidationError(f"unknown samples {kind!r} / sampling {sampling!r}")
    rng = np.random.default_rng(seed)
    shape = (n, 1) if sampling == "paper-correlated" else (n, 3)
    draw = (
        rng.standard_normal(shape)
        if kind == "stochastic"
        else unc.k_s * (2 * rng.random(shape) - 1)
    )
    z = np.broadcast_to(draw, (n, 3))
    return (
        mu_k + unc.sigma_k * z[:, 0],
        unc.mu_J + unc.sigma_J * z[:, 1],
        unc.mu_xi20 + unc.sigma_xi20 * z[:, 2],
    )


def run_systems(
    tasks: list[tuple[Any, ...]], executor: Any = None, *, progress: bool = False
) -> list[ClosedLoopStats]:
    """Simulate the closed-loop systems ``tasks``: samples, then one pass of their campaigns.

    Every task is ``(system, kind, sampling, ref, mu_k, n, seed, unc, dt)``; the campaigns
    share the executor's workers (:func:`msmpc.experiments.run_simulation_campaigns`), each
    summarised as soon as it completes.
    """
    campaigns = []
    for system, kind, sampling, ref, mu_k, n, seed, unc, dt in tasks:
        k, J, xi = plant_samples(mu_k, kind, sampling, n, seed, unc)
        campaigns.append(tracking_campaign(system, kind, ref, k, J, xi, seed=seed, dt=dt))
    return run_simulation_campaigns(
        campaigns, executor=executor, progress=progress, reduce=system_stats
    )
