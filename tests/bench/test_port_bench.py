"""bench.port_bench: which report fields differ, the result rows, its arguments."""

import pytest

from bench import port_bench as pb


def test_differing_fields_name_each_leaf_and_skip_timings():
    old = {"verdict": "fail", "date": "a", "performance": {"x": 1}, "deltas": {"r": [1, 2]}}
    new = {"verdict": "fail", "date": "b", "performance": {"x": 2}, "deltas": {"r": [1, 3]}}
    assert pb.differing_fields(old, new) == [".deltas.r[1]"]
    assert pb.differing_fields(old, old) == []
    assert pb.differing_fields({"a": 1}, {"b": 1}) == [".a", ".b"]
    assert pb.differing_fields({"a": [1]}, {"a": [1, 2]}) == [".a"]


def test_rows_are_medians_and_the_old_over_ours_ratio():
    runs = {
        "old": [{"wall_s": 10.0, "cpu_s": 8.0}, {"wall_s": 30.0, "cpu_s": 6.0}],
        "new": [{"wall_s": 5.0, "cpu_s": 4.0}, {"wall_s": 15.0, "cpu_s": 2.0}],
    }
    wall, cpu = pb.rows(runs, "commit 2ea6f5e")
    assert (wall["peer"], wall["ours"], wall["ratio"], wall["unit"]) == (20.0, 10.0, 2.0, "s")
    assert (cpu["peer"], cpu["ours"], cpu["ratio"], cpu["unit"]) == (7.0, 3.0, 7.0 / 3.0, "CPU s")


def test_rounds_below_one_are_refused_and_no_argv_means_the_defaults():
    with pytest.raises(SystemExit):
        pb._arguments(["--rounds", "0"])
    args = pb._arguments(None)
    assert args.rounds == 2 and args.old is None and not args.evade_as_old
