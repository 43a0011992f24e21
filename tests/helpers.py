"""One tolerance helper for oracle tests."""

import numpy as np


def assert_close(actual, expected, atol, rtol=0.0, what=""):
    """Assert arrays agree within atol + rtol * |expected|; report the worst element."""
    a, e = np.asarray(actual, np.float64), np.asarray(expected, np.float64)
    err = np.abs(a - e) - (atol + rtol * np.abs(e))
    if np.any(err > 0) or a.shape != e.shape:
        i = np.unravel_index(np.argmax(err), err.shape) if err.size else ()
        raise AssertionError(
            f"{what}: shapes {a.shape} vs {e.shape}; worst at {i}: {a[i] if a.size else a} vs "
            f"{e[i] if e.size else e} (atol {atol}, rtol {rtol})"
        )
