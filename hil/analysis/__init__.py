"""Studies on runs and recordings: the paper's reproduction, replay, reports and figures, tuning
sweeps, regression against reference recordings, and the fault matrix."""
