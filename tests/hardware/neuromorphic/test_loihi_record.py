"""The Loihi emulator's record is read once, when the backend is built (never per build)."""

import json

import pytest

from qnm_hw.hardware import records
from qnm_hw.hardware.neuromorphic import NetworkSpec, load_backend
from qnm_hw.hardware.records import shipped_records_dir, user_record_path
from qnm_hw.spiking.guard import guard_for

SHIPPED = shipped_records_dir() / "loihi-emu.json"


@pytest.fixture
def reads(monkeypatch):
    """Every record file read from now on (a spy on the one reader, which still reads)."""
    seen = []
    real = records._read

    def spy(path):
        seen.append(str(path))
        return real(path)

    monkeypatch.setattr(records, "_read", spy)
    return seen


def test_the_record_is_read_once_not_per_dynamics_or_build(reads):
    backend = load_backend("loihi-emu")
    assert reads == [str(SHIPPED)]
    factors = json.loads(SHIPPED.read_text())["scale_factors"]
    spec = NetworkSpec.random(41, 16, 9, seed=0, steps=5, guard=guard_for(41, 9))
    for _ in range(3):
        assert backend.dynamics().mapping.scale_factors == factors
    for n in (1, 2):
        with backend.build(spec, n) as runner:
            assert runner.mapping.scale_factors == factors
    assert reads == [str(SHIPPED)]  # no re-read
    assert backend.calibration.origin == "profile"


def test_the_users_record_wins_and_the_twin_maps_with_it(reads, user_data):
    data = json.loads(SHIPPED.read_text())
    data["scale_factors"] = {"hidden": 0.5, "guard": 2.0}
    mine = user_record_path("loihi-emu")
    mine.parent.mkdir(parents=True)
    mine.write_text(json.dumps(data))
    backend = load_backend("loihi-emu")
    assert backend.mapped_options().scale_factors == {"hidden": 0.5, "guard": 2.0}
    twin = load_backend("loihi-twin")  # trains through loihi-emu's twin: the same mapping
    assert twin.calibration.path == str(mine) and twin.calibration.origin == "user"
    assert twin.dynamics().mapping.scale_factors == {"hidden": 0.5, "guard": 2.0}
    twin.dynamics()
    assert reads == [str(mine), str(mine)]  # once per backend built, none per dynamics()
    bare = load_backend("loihi-emu", use_profile_calibration=False)
    assert bare.calibration is None and bare.mapped_options().scale_factors == {}
