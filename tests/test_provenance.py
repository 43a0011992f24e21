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
