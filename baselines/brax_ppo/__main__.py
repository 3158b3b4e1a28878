"""`python -m baselines.brax_ppo [train|eval|export] ...` (see baselines.brax_ppo.cli)."""

from baselines.brax_ppo.cli import main

raise SystemExit(main())
