"""Running: the problem, the trial-by-trial campaign, safeguards, the runner and the history."""
