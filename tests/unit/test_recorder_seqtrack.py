"""SeqTracker: gaps, restarts, duplicates, rates, and the printed summary."""
import pytest

from robovie.recorder import SeqTracker, format_summary

MS = 1_000_000


def _feed(tr, key, seqs, dt_ns=5 * MS):
    for i, s in enumerate(seqs):
        tr.observe(key, s, i * dt_ns)


def test_contiguous_stream_has_no_loss_and_a_rate():
    tr = SeqTracker()
    _feed(tr, "a", range(5, 206))  # recorder started late: leading seqs are not lost
    k = tr.summary()["keys"]["a"]
    assert (k["count"], k["lost"], k["gaps"], k["restarts"]) == (201, 0, 0, 0)
    assert k["rate_hz"] == pytest.approx(200.0)
    assert k["first_seq"] == 5 and k["last_seq"] == 205


def test_gaps_count_lost_samples_and_are_listed():
    tr = SeqTracker()
    _feed(tr, "a", [0, 1, 2, 5, 6, 10])
    s = tr.summary()
    k = s["keys"]["a"]
    assert k["gaps"] == 2 and k["lost"] == 2 + 3 and s["lost"] == 5
    assert [g[:2] for g in k["gap_list"]] == [[2, 5], [6, 10]]


def test_restart_at_zero_is_a_new_run_not_a_negative_gap():
    tr = SeqTracker()
    _feed(tr, "a", [100, 101, 102, 0, 1, 2])
    k = tr.summary()["keys"]["a"]
    assert k["restarts"] == 1 and k["lost"] == 0 and k["gaps"] == 0


def test_restart_whose_first_samples_were_missed_counts_them():
    tr = SeqTracker()
    _feed(tr, "a", [100, 101, 3, 4])
    k = tr.summary()["keys"]["a"]
    assert k["restarts"] == 1 and k["lost_at_restart"] == 3 and k["lost"] == 3


def test_duplicates_and_invalid_are_counted_per_key():
    tr = SeqTracker()
    _feed(tr, "a", [0, 1, 1, 2])
    _feed(tr, "b", [0, 1])
    tr.observe_invalid("b", 99 * MS)
    s = tr.summary()
    assert s["keys"]["a"]["duplicates"] == 1 and s["keys"]["a"]["lost"] == 0
    assert s["keys"]["b"]["invalid"] == 1 and s["invalid"] == 1
    assert s["keys"]["b"]["rate_hz"] == pytest.approx(200.0)  # invalid not in the rate


def test_bad_seq_is_refused():
    with pytest.raises(ValueError):
        SeqTracker().observe("a", -1, 0)
    with pytest.raises(ValueError):
        SeqTracker().observe("a", True, 0)


def test_format_summary_says_whether_anything_was_lost():
    tr = SeqTracker()
    _feed(tr, "robovie/imu/raw", range(10))
    assert "nothing lost" in format_summary(tr.summary())
    _feed(tr, "robovie/orient", [0, 4])
    text = format_summary(tr.summary())
    assert "LOST 3" in text and "robovie/orient" in text


from hypothesis import given, strategies as st


@given(st.lists(st.booleans(), min_size=2, max_size=300))
def test_lost_equals_the_samples_dropped_between_first_and_last_kept(keep):
    kept = [i for i, k in enumerate(keep) if k]
    tr = SeqTracker()
    _feed(tr, "a", kept)
    if not kept:
        assert tr.summary()["lost"] == 0
        return
    k = tr.summary()["keys"]["a"]
    assert k["lost"] == (kept[-1] - kept[0] + 1) - len(kept)
    assert k["count"] == len(kept) and k["restarts"] == 0
