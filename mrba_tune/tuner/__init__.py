"""Tuning: the CasADi/IPOPT tuner for the proposed controller and the PID baseline, its stage
function and the fair baselines (scipy Nelder-Mead, differential evolution) it is measured against.

The notebook function is :func:`mrba_tune.tune` (:func:`mrba_tune.api.tune`).
"""
