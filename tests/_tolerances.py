"""Named closeness criteria for the science tests."""

from __future__ import annotations

import numpy as np


def assert_rel_close(actual, expected, rtol: float, what: str = "") -> None:  # type: ignore[no-untyped-def]
    """Relative closeness with a message that says what was compared and the worst error."""
    a = np.asarray(actual)
    e = np.asarray(expected)
    err = np.abs(a - e) / np.maximum(np.abs(e), 1e-300)
    worst = float(np.max(err))
    assert worst <= rtol, f"{what}: worst relative error {worst:.3e} > {rtol:.1e}"
