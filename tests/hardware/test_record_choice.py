"""Which record a backend uses: the caller's, else the user's newest for the profile, else the
profile's; read, checked and applied once, when the backend is built."""

import hashlib
import json

import numpy as np
import pytest

from qnm_hw.core.errors import ConfigError
from qnm_hw.core.registry import load_profile
from qnm_hw.hardware.quantum import load_backend
from qnm_hw.hardware.records import (
    RecordChoice,
    choose_record,
    shipped_records_dir,
    user_record_path,
)

SHIPPED = shipped_records_dir() / "aer-noisy.json"
#: A confusion no device reports: the user's record is the one applied when qubit 3 reads it.
MINE = [[0.9, 0.3], [0.1, 0.7]]


def _users_record(edit=None) -> bytes:
    """The shipped aer-noisy record, edited, written where `qnm-hw calibrate` writes it."""
    data = json.loads(SHIPPED.read_text())
    data["readout_confusion"][3] = MINE
    if edit is not None:
        edit(data)
    path = user_record_path("aer-noisy")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path.read_bytes()


def test_the_caller_wins_then_the_users_record_then_the_profiles(user_data):
    profile = load_profile("aer-noisy")
    assert choose_record(profile, None, "aer-noisy.json") == RecordChoice(SHIPPED, "profile")
    _users_record()
    mine = user_data / "qnm-hw" / "calibration" / "aer-noisy.json"
    assert choose_record(profile, None, "aer-noisy.json") == RecordChoice(mine, "user")
    assert choose_record(profile, None, "aer-noisy.json", user=False).origin == "profile"
    assert choose_record(profile, SHIPPED, "aer-noisy.json") == RecordChoice(SHIPPED, "explicit")
    assert choose_record(load_profile("aer-statevector"), None, None) is None


def test_a_quantum_backend_applies_the_users_record(user_data):
    raw = _users_record()
    be = load_backend("aer-noisy")
    src = be.calibration
    assert src.origin == "user" and src.path == str(user_record_path("aer-noisy"))
    assert src.sha256 == hashlib.sha256(raw).hexdigest()
    np.testing.assert_allclose(be.readout_confusions([3])[0], MINE)
    explicit = load_backend("aer-noisy", calibration=SHIPPED)
    assert explicit.calibration.origin == "explicit" and explicit.calibration.path == str(SHIPPED)
    assert not np.allclose(explicit.readout_confusions([3])[0], MINE)
    assert load_backend("aer-noisy", use_profile_calibration=False).record is None


def test_a_stale_user_record_is_refused_with_how_to_bypass_it(user_data):
    _users_record(lambda d: d["versions"].__setitem__("qiskit-aer", "0.1.0"))
    with pytest.raises(ConfigError) as info:
        load_backend("aer-noisy")
    msg = str(info.value)
    assert "stale" in msg and str(user_record_path("aer-noisy")) in msg
    assert "--calibration FILE" in msg and "\n" not in msg


def test_a_record_of_the_other_kind_is_refused_even_when_forced(tmp_path):
    neuro = shipped_records_dir() / "loihi-emu.json"
    with pytest.raises(ConfigError, match="is a neuromorphic record"):
        load_backend("aer-noisy", calibration=neuro)
