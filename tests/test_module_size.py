"""No module of the package outside tests grows past about 500 lines (issue 14): a big module is
split along its seams, not extended. The allow-list names the modules still waiting for their
split; it may only shrink."""

from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "segwalk_mjx"
MAX_LINES = 500
# Remove an entry once its module is under the limit.
ALLOWED_OVER: set[str] = set()


def module_lines() -> dict[str, int]:
    return {path.relative_to(PACKAGE).as_posix(): len(path.read_text().splitlines()) for path in PACKAGE.rglob("*.py")}


def test_no_module_outside_the_allow_list_exceeds_500_lines():
    lines = module_lines()
    assert "metrics/gait.py" in lines and "report/report.py" in lines  # the walk found the package
    too_big = {name: n for name, n in lines.items() if n > MAX_LINES and name not in ALLOWED_OVER}
    assert not too_big, f"modules over {MAX_LINES} lines, split them along their seams: {too_big}"


def test_the_allow_list_names_only_modules_still_over_the_limit():
    lines = module_lines()
    stale = {name: lines.get(name) for name in ALLOWED_OVER if lines.get(name, 0) <= MAX_LINES}
    assert not stale, f"no longer over {MAX_LINES} lines (or gone): drop them from ALLOWED_OVER: {stale}"
