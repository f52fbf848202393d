"""The spiking Q-network both spiking algorithms share (docs/layout.md).

:mod:`qnm_hw.spiking.learner`: the differentiable twin of a :class:`~qnm_hw.hardware.
neuromorphic.NetworkSpec` (:class:`~qnm_hw.spiking.learner.SpikingQNetwork`), its DQN with
demonstrations (:class:`~qnm_hw.spiking.learner.SpikingDQN`) and replay; :mod:`qnm_hw.spiking.
readout`: its population-coded Q readout, which VDN+SNN's dense twin
(:mod:`qnm_hw.algorithms.vdn_dqn`) decodes with too; :mod:`qnm_hw.spiking.guard`: the
inhibitory guard built from the forest's geometry; :mod:`qnm_hw.spiking.adaptation`: fitting a
trained network to another chip's dynamics (the port's fine-tune). The hybrid
(:mod:`qnm_hw.hybrid`) and VDN+SNN (:mod:`qnm_hw.algorithms.vdn_snn`) both train this network,
which is why it sits below both rather than inside the hybrid.
"""
