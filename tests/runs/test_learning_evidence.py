"""Evidence of learning on the demo preset over 3 seeds (slow: `make test-slow`)."""

import numpy as np
import pytest

from qnm_hw.evaluation.evidence import evidence


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    return evidence(tmp_path_factory.mktemp("evidence"), seeds=3, preset="demo")


@pytest.mark.slow
def test_trained_hybrid_beats_random_and_untrained_on_coverage(rows):
    for r in rows:
        assert r["trained_coverage"] > r["random_coverage"], r
        assert r["trained_coverage"] > r["untrained_coverage"], r


@pytest.mark.slow
def test_safety_layers_lower_violations(rows):
    mean = {k: np.mean([r[k] for r in rows]) for k in rows[0] if k != "seed"}
    assert mean["trained_violation_rate"] < mean["safety_off_violation_rate"], mean
