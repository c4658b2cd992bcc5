"""The SASA inner LP needs no equilibration: raw and equilibrated solves agree."""

import numpy as np
import pytest

from uccd.inner import InnerLP


@pytest.mark.parametrize("k", [0.5, 3.0, 20.0, 200.0])
@pytest.mark.parametrize("J", [0.3, 1.0, 3.0])
@pytest.mark.parametrize("method", ["trapezoidal", "zoh"])
def test_raw_and_equilibrated_inner_lps_agree(k, J, method):
    raw = InnerLP(nt=60, method=method).solve(k, J, xi20=0.1)
    scaled = InnerLP(nt=60, method=method, equilibrate=True).solve(k, J, xi20=0.1)
    assert raw.ok and scaled.ok
    assert raw.objective == pytest.approx(scaled.objective, rel=1e-6)
    # the controls are unique only while the terminal bound u_max / k is inactive
    np.testing.assert_allclose(raw.x[-1], scaled.x[-1], atol=1e-6)
    if raw.objective < 0.999 / k:
        np.testing.assert_allclose(raw.u, scaled.u, atol=1e-5)


def test_equilibrate_must_be_a_bool():
    import msmpc

    with pytest.raises(msmpc.ValidationError, match="equilibrate"):
        InnerLP(nt=10, equilibrate="no")
