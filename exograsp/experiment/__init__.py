"""``exograsp experiment``: the paper's grasp experiment end to end (Sec. VI-VII) and
``exograsp infer``: demonstrations through the teleop loop, synergy space, shape spaces,
training pairs, GPs, the simulated lift evaluation with ablations, and the report.

Modules: ``demos`` (teleoperated demonstrations), ``train`` (a category's grasp model),
``evaluate`` (novel objects, lift trials, ablations), ``report`` (OUT/report.md and plots),
``run`` (the whole experiment), ``cli`` (the commands).
"""
