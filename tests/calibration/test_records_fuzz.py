"""Calibration records mutated at random: each is either still valid or refused cleanly."""

import json
import math

from hypothesis import HealthCheck, given, settings

from qnm_hw.core.errors import UserError
from qnm_hw.hardware.records import parse_record, read_record
from tests.conftest import ROOT
from tests.fuzz_mutations import FUZZ_CASES, mutated

RECORD = json.loads((ROOT / "calibration" / "records" / "aer-noisy.json").read_text())
# The jobs' raw data (4032 mitigation estimates, every readout count) is kept, not validated:
# one entry each suffices to mutate, and all of it makes each example's repr exceed
# hypothesis's 30 kB limit (HypothesisWarning, an error here).
for _job in ("mitigation", "readout"):
    RECORD["jobs"][_job]["raw"] = RECORD["jobs"][_job]["raw"][:1]


def _finite(obj):
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, dict):
        return all(_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite(v) for v in obj)
    return True


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=mutated(RECORD))
def test_mutated_records_are_valid_or_refused(doc, tmp_path_factory):
    FUZZ_CASES["calibration records"] += 1
    try:
        rec = parse_record(doc)
    except UserError as err:
        assert "\n" not in str(err)
    else:
        assert _finite(rec.to_json())  # nothing non-finite slipped through
    path = tmp_path_factory.mktemp("rec") / "r.json"
    path.write_text(json.dumps(doc, allow_nan=True))
    try:
        read_record(path)
    except UserError:
        pass
