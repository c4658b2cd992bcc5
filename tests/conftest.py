import matplotlib
import numpy as np
import pytest

import msmpc

matplotlib.use("Agg")


def sasa_systems(vertices, dt=1 / 99, method="zoh"):
    return [
        msmpc.LinearSystem(A=[[0, 1], [-k / J, 0]], B=[[0], [1 / J]]).discretize(
            dt=dt, method=method
        )
        for k, J in vertices
    ]


@pytest.fixture
def sasa_vertices():
    return msmpc.Box(lower=[2.4, 0.55], upper=[3.6, 1.45]).vertices()


@pytest.fixture
def sasa_problem(sasa_vertices):
    def make(robust_horizon=1, horizon=99, **kw):
        v = sasa_vertices
        opts = dict(
            terminal_cost=msmpc.QuadraticCost(Q=np.diag([0.0, 200.0]), q=[-1.0, 0.0]),
            u_min=-1.0,
            u_max=1.0,
            terminal_x_max=np.column_stack([1.0 / v[:, 0], np.full(len(v), np.inf)]),
        )
        opts.update(kw)
        return msmpc.MultiStageProblem(
            systems=sasa_systems(v, dt=1 / horizon),
            horizon=horizon,
            robust_horizon=robust_horizon,
            **opts,
        )

    return make


def random_problem(seed, n_scenarios=3, horizon=6, nx=3, nu=2, robust_horizon=1, **kw):
    """A random, strictly convex, feasible multi-stage problem."""
    rng = np.random.default_rng(seed)
    systems = []
    for _ in range(n_scenarios):
        A = rng.normal(size=(nx, nx))
        A = 0.95 * A / max(1.0, np.max(np.abs(np.linalg.eigvals(A))))
        B = rng.normal(size=(nx, nu))
        systems.append(msmpc.DiscreteSystem(A, B))
    M = rng.normal(size=(nx, nx))
    cost = msmpc.QuadraticCost(
        Q=M @ M.T + 0.1 * np.eye(nx),
        R=np.eye(nu) * rng.uniform(0.1, 1.0),
        q=rng.normal(size=nx),
        r=rng.normal(size=nu),
    )
    opts = dict(
        stage_cost=cost,
        terminal_cost=msmpc.QuadraticCost(Q=np.eye(nx) * 2.0, q=rng.normal(size=nx)),
        u_min=-1.0,
        u_max=1.0,
        x_min=-5.0,
        x_max=5.0,
    )
    opts.update(kw)
    return msmpc.MultiStageProblem(
        systems=systems, horizon=horizon, robust_horizon=robust_horizon, **opts
    ), rng.normal(size=nx) * 0.5


def random_affine_systems(rng, n_sys: int, nx: int, nu: int, nw: int):
    """Stable random (A, B, c, E) lists: spectral radius <= 0.9, small offsets and E."""
    A, B, c, E = [], [], [], []
    for _ in range(n_sys):
        a = rng.normal(size=(nx, nx))
        A.append(0.9 * a / max(1.0, np.max(np.abs(np.linalg.eigvals(a)))))
        B.append(rng.normal(size=(nx, nu)))
        c.append(0.1 * rng.normal(size=nx))
        E.append(0.2 * rng.normal(size=(nx, nw)))
    return A, B, c, E
