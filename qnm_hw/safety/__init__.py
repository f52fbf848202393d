"""Safety layers any algorithm can wear, in training and in evaluation (docs/layout.md).

:mod:`qnm_hw.safety.shield`: the shield, the actions an observation shows unsafe and their
replacement by the best-ranked safe one. The hybrid wears it (``[safety] shield``); any other
algorithm wears it as the row ``ALGO+shield`` (:mod:`qnm_hw.algorithms.shielded`).
"""
