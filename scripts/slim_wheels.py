"""Shrink .whl/ (from ../shared/tools/device-wheels) to fit the device's 64 MiB carry limit: drop
pyopengl (rendering only; the device runs with MUJOCO_GL=disable), mujoco-mjx's test data (6.5 MB
of its 7.3 MB wheel) and mujoco's experimental studio viewer (15 MB of its 27 MB wheel from 3.17
on), none of them imported by a sweep, rewriting each wheel's RECORD to match.

Usage: python scripts/slim_wheels.py [.whl]
"""

import pathlib
import sys
import zipfile

# Wheel name pattern -> folder inside it that a sweep never imports.
UNUSED = {"mujoco_mjx-*.whl": "mujoco/mjx/test_data/", "mujoco-[0-9]*.whl": "mujoco/experimental/"}


def slim(folder: pathlib.Path):
    for wheel in folder.glob("[Pp]y[Oo]pen[Gg][Ll]-*.whl"):
        wheel.unlink()
    for pattern, unused in UNUSED.items():
        for wheel in folder.glob(pattern):
            _drop(wheel, unused)
    total = sum(p.stat().st_size for p in folder.glob("*.whl"))
    print(f"{folder}: {total / 2**20:.1f} MiB of wheels")


def _drop(wheel: pathlib.Path, unused: str):
    """Rewrite `wheel` without the files under `unused`."""
    tmp = wheel.with_suffix(".tmp")
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            if info.filename.startswith(unused):
                continue
            data = src.read(info.filename)
            if info.filename.endswith(".dist-info/RECORD"):
                data = b"\n".join(line for line in data.split(b"\n") if not line.startswith(unused.encode()))
            dst.writestr(info, data)
    tmp.replace(wheel)


if __name__ == "__main__":
    slim(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ".whl"))
