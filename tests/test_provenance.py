"""Which code and which card a run's chunks came from: the resume warning, the report's commit
text and its device text."""

from segwalk_mjx.sweep.runtime import code_change_warning, commits_text, devices_text

A = {"commit": "a" * 40, "dirty": False}
B = {"commit": "b" * 40, "dirty": False}


def test_same_clean_commit_gives_no_warning():
    assert code_change_warning(A, dict(A)) is None


def test_other_commit_or_uncommitted_changes_are_named():
    text = code_change_warning(A, B)
    assert "b" * 12 in text and "a" * 12 in text and text.startswith("warning:")
    # Same commit but a dirty tree: the code may differ, so it is said.
    assert "uncommitted changes" in code_change_warning(A, {**A, "dirty": True})
    # A run started before sessions recorded a commit: unknown, said so.
    assert "unknown" in code_change_warning(None, A)


def test_commits_text_lists_each_commit_once_in_session_order():
    manifest = {"git": A, "sessions": [{}, {"git": dict(A)}, {"git": B}, {"git": B}]}
    assert commits_text(manifest) == f"{'a' * 12}, then {'b' * 12}"
    assert commits_text({"git": {**A, "dirty": True}, "sessions": [{}]}) == f"{'a' * 12} (dirty)"
    assert commits_text({}) == "?"


def test_devices_text_names_each_card_with_its_chunks():
    h100, h200 = "NVIDIA H100 80GB HBM3", "NVIDIA H200"
    manifest = {"device": {"device_kind": h100}, "sessions": [{"device_kind": h100}, {"device_kind": h200}, {}]}
    ledger = [{"chunk": c, "session": s} for c, s in [(0, 0), (1, 0), (2, 0), (3, 1), (5, 1), (6, 1), (4, 2)]]
    # Session 2 recorded no card: the run's first is assumed, and chunk 4 joins the H100's.
    assert devices_text(manifest, ledger) == f"{h100} (chunks 0-2, 4), {h200} (chunks 3, 5-6)"
    assert devices_text(manifest, ledger[:3]) == h100  # one card: named once
    assert devices_text({}, []) == "?"


def _runtime_info(start_jax_first: bool) -> dict:
    """configure_runtime's manifest info in a fresh interpreter (this one's JAX has started)."""
    import json
    import subprocess
    import sys

    code = (
        "import json, os; os.environ.pop('XLA_FLAGS', None); import jax\n"
        + ("jax.devices()\n" if start_jax_first else "")
        + "from segwalk_mjx.sweep.runtime import Runtime, configure_runtime\n"
        "info = configure_runtime(Runtime(device='cpu', use_cache=False), log=lambda m: None)\n"
        "print(json.dumps({k: info[k] for k in ('xla_flags', 'jax_started_before_runtime')}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_manifest_says_when_jax_started_before_its_flags_were_set():
    before = _runtime_info(start_jax_first=False)
    assert before["jax_started_before_runtime"] is False
    late = _runtime_info(start_jax_first=True)
    assert late["jax_started_before_runtime"] is True
    # The CPU determinism flag is recorded only where it could still take effect.
    import platform

    if platform.machine().lower() in ("x86_64", "amd64"):
        assert "xla_cpu_max_isa" in before["xla_flags"] and "xla_cpu_max_isa" not in late["xla_flags"]


def test_a_copied_tree_names_its_source_commit(monkeypatch):
    """The GPU host's copy carries another commit's .git: the commit set by the host is recorded,
    git's own answer kept beside it; without the variable git answers."""
    from segwalk_mjx.sweep.runtime import git_info

    monkeypatch.delenv("SEGWALK_SOURCE_COMMIT", raising=False)
    plain = git_info()
    monkeypatch.setenv("SEGWALK_SOURCE_COMMIT", "c" * 40)
    named = git_info()
    assert named["commit"] == "c" * 40 and named["dirty"] is None
    assert named["checkout_commit"] == plain["commit"] and named["source"] == "SEGWALK_SOURCE_COMMIT"
