"""Reference rig in MuJoCo (optional extra ``[sim]``) and the recorder of the bundled bags.

Never imports :mod:`flexmanip_estimator.model` (this is the estimator model's independent
reference). Entry points: ``flexmanip-simulate`` (:mod:`.cli`) and
``python -m flexmanip_estimator.sim.make_bags`` (regenerates ``bags/``).
"""
