"""Tuning: the CasADi/IPOPT tuner for the proposed controller and the PID baseline."""
