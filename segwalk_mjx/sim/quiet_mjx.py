"""``mujoco.mjx``, imported without its stdout notice about the optional warp backend.

Modules of this package take ``mjx`` from here (``from segwalk_mjx.sim.quiet_mjx import mjx``).
"""


def _import_mjx_quietly():
    """Import ``mujoco.mjx`` without its stdout notice about the optional warp backend.

    mujoco-mjx prints ``Failed to import warp: No module named 'warp'`` (and the same for
    mujoco_warp) with ``print`` whenever warp is not installed, which it need not be: MJX's JAX
    backend is what we use. That notice is dropped so stdout holds only results; anything else
    printed during the import (warp installed but broken, ...) goes to stderr, and an import
    error of mjx itself propagates unchanged.
    """
    import contextlib
    import io
    import re
    import sys

    if "mujoco.mjx" in sys.modules:
        return
    expected = re.compile(r"^Failed to import (mujoco_)?warp: No module named '(mujoco_)?warp(\.\w+)*'$")
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            import mujoco.mjx  # noqa: F401
    finally:
        for line in buf.getvalue().splitlines():
            if line.strip() and not expected.match(line.strip()):
                print(line, file=sys.stderr)


_import_mjx_quietly()
from mujoco import mjx  # noqa: E402  (after the quiet import above, which caches the module)

__all__ = ["mjx"]
