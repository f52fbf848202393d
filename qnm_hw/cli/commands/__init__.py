"""The ``qnm-hw`` commands, one module per group; :mod:`qnm_hw.cli.app` registers them.

* :mod:`.settings`: ``backends``, ``show-config`` (what a run would use).
* :mod:`.runs`: ``run``, ``train``, ``evaluate``, ``resume``, ``report``.
* :mod:`.calibrate`: ``calibrate``.
* :mod:`.bundles`: ``export``, ``port``.
* :mod:`.studies`: ``evidence``, ``compare``, ``robustness``.

A command parses its flags, drives the layer it names, and hands its result to
:func:`qnm_hw.cli.render.show`. Each imports the layer it drives (runs, evaluation,
calibration) when it runs, not at start-up: those pull in torch, Qiskit and Nengo (about 6 s of
imports on this machine against 0.5 s for the CLI's own modules), which ``--help``,
``backends`` and a bad-input error should not pay.
"""
