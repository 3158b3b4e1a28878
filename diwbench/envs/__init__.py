"""Environments for closed-loop DIW control (Brax `Env`s), their observation, reward and metrics.

`OutlineEnv` / `InfillEnv` (diwbench.envs.print_env) are the tasks' MDPs; `diwbench.make(id)`
builds one from a registered task spec. `observation` renders the in-situ nozzle view,
`reward` the privileged whole-bed reward, `metrics` the paper's evaluation metrics, `route`
the arc-length path look-ups and `wrappers` the training wrappers (fresh slice per episode).
Importing this package registers every task with Brax as "diwbench/<id>". Units: mm, s.
"""

from diwbench.envs.print_env import InfillEnv, OutlineEnv, PrintEnv, PrintState
from diwbench.registry import register_with_brax as _register

_register()

__all__ = ["InfillEnv", "OutlineEnv", "PrintEnv", "PrintState"]
