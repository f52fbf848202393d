"""Evidence of learning on the demo preset over 3 seeds (slow: `make test-slow`)."""

import numpy as np
import pytest

from qnm_hw.evaluation.evidence import evidence


@pytest.mark.slow
def test_trained_hybrid_beats_random_and_untrained_and_safety_lowers_violations(tmp_path):
    rows = evidence(tmp_path, seeds=3, preset="demo")
    mean = {k: np.mean([r[k] for r in rows]) for k in rows[0] if k != "seed"}
    for r in rows:
        assert r["trained_coverage"] > r["random_coverage"], r
        assert r["trained_coverage"] > r["untrained_coverage"], r
    assert mean["trained_violation_rate"] < mean["safety_off_violation_rate"], mean
