"""Environments for closed-loop DIW control: observation renderer, rewards and metrics.

`diwbench.envs.observation` renders the in-situ nozzle view, `diwbench.envs.reward` the
privileged whole-bed reward and `diwbench.envs.metrics` the paper's evaluation metrics.
Units: mm.
"""
