"""The benchmark protocol: frozen held-out suites (`suites`), the score of a policy against
the path planner on a suite over fixed flow-noise draws (`submission`), the training guard that
keeps held-out slices out of training (`guard`), and the leaderboard built from submission
records (`leaderboard`). docs/leaderboard.md describes it for users."""
