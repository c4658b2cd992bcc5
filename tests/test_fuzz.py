"""Property-based fuzz (bounded, about 10 s): random trees against the independent formulation.

The full run of 1,000+ cases is ``python tests/fuzz_trees.py``.
"""

import numpy as np
from fuzz_trees import check_case, draw_case
from hypothesis import given, settings
from hypothesis import strategies as st


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.integers(min_value=0, max_value=2**32 - 1))
def test_random_trees_agree_with_independent_formulation(seed):
    case = draw_case(np.random.default_rng(seed))
    ok, msg = check_case(case)
    assert ok, f"{case}: {msg}"
