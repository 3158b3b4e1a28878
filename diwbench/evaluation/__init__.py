"""The evaluation protocol: print slices with a policy (`rollout.print_slices`), two controllers
paired under the same flow-noise draws (`paired`), and the paper's statistics of the paired
improvement (`stats`), how much of the flow noise a speed follows (`flow_tracking`), and the
figures (`plots`)."""
