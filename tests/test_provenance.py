"""Which code a run's chunks came from: the resume warning and the report's commit text."""

from segwalk_mjx.sweep.runtime import code_change_warning, commits_text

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
