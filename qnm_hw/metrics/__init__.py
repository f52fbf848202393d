"""Generic measures of policies and traces, shared by the learners, the driver and the reports.

:mod:`qnm_hw.metrics.information`: entropies, KL divergence, the flat-plan G-test, entropy
reduction; :mod:`qnm_hw.metrics.causal`: the causal decision graph of a recorded episode. Only
numpy and the observation layout: any layer above the environment may use them.
"""
