"""The benchmark's reference controllers and its policies by name or file.

- `planner`: the paper's baseline, the path planner's plan at a constant calibrated speed
  (`calibration`, whose shipped records are the benchmark's frozen data);
- `width_feedback`, `flow_estimate`: hand-written closed-loop laws on the observation
  (`law_inputs` checks what they read);
- `flow_oracle`: a privileged bound that reads the env's flow noise;
- `spec`: POLICY strings (`baseline`, `flow-estimate:1.0`, a run directory, ...) as policies;
- `checkpoint`, `bundle`: trained policies loaded from a PPO run directory or a policy bundle
  (`brax_compat` holds the Brax fixes that loading needs).

Every policy is `policy_fn(obs, key) -> actions`, batched: obs {"pixels/view": (N, 84, 84, 3),
...} -> (N, 2) actions in [-1, 1] (speed, offset).
"""
