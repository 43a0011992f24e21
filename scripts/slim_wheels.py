"""Shrink .whl/ (from ../shared/tools/device-wheels) to fit the device's 64 MiB carry limit: drop
pyopengl (rendering only; the device runs with MUJOCO_GL=disable) and mujoco-mjx's test data
(6.5 MB of its 7.3 MB wheel, never imported), rewriting that wheel's RECORD to match.

Usage: python scripts/slim_wheels.py [.whl]
"""

import pathlib
import sys
import zipfile

TEST_DATA = "mujoco/mjx/test_data/"


def slim(folder: pathlib.Path):
    for wheel in folder.glob("[Pp]y[Oo]pen[Gg][Ll]-*.whl"):
        wheel.unlink()
    for wheel in folder.glob("mujoco_mjx-*.whl"):
        tmp = wheel.with_suffix(".tmp")
        with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename.startswith(TEST_DATA):
                    continue
                data = src.read(info.filename)
                if info.filename.endswith(".dist-info/RECORD"):
                    data = b"\n".join(line for line in data.split(b"\n") if not line.startswith(TEST_DATA.encode()))
                dst.writestr(info, data)
        tmp.replace(wheel)
    total = sum(p.stat().st_size for p in folder.glob("*.whl"))
    print(f"{folder}: {total / 2**20:.1f} MiB of wheels")


if __name__ == "__main__":
    slim(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else ".whl"))
