"""The run's hardware line and the note a resumed run prints when its records changed."""

from qnm_hw.runs.hardware import changed_records, hardware_line

REC = {"path": "/u/aer-noisy.json", "sha256": "ab" * 32, "origin": "user", "created": "t"}
QUANTUM = {
    "backend": "aer-noisy",
    "record": REC,
    "mitigation": {"setting": ["readout", "zne"], "resolved": "readout+zne"},
    "layout": {"initial_layout": [2, 1, 0]},
}
NEURO = {"backend": "nengo-cpu", "record": None, "takes_records": False}


def test_the_line_names_each_backend_its_record_mitigation_and_layout():
    line = hardware_line({"neuromorphic": NEURO, "quantum": QUANTUM})
    assert line == (
        "hardware: quantum aer-noisy: record /u/aer-noisy.json (user, sha256 abababababab), "
        "mitigation readout+zne -> readout+zne, layout [2, 1, 0]; neuromorphic nengo-cpu: "
        "no record"
    )
    assert hardware_line({}).startswith("hardware: none")


def test_a_resumed_session_says_when_a_record_changed():
    first = {"hardware": {"quantum": QUANTUM, "neuromorphic": NEURO}}
    same = {"hardware": {"quantum": QUANTUM, "neuromorphic": NEURO}}
    assert changed_records([first, same]) == []
    new = {**QUANTUM, "record": {**REC, "sha256": "cd" * 32}}
    (note,) = changed_records([first, {"hardware": {"quantum": new, "neuromorphic": NEURO}}])
    assert "quantum backend's calibration record changed" in note
    assert "/u/aer-noisy.json (sha256 abababababab)" in note and "not identical" in note
    # A first session, or a run from before sessions recorded their hardware: nothing to say.
    assert changed_records([same]) == [] and changed_records([{}, same]) == []
