"""Closed-loop simulation: the per-step and batched loops, the CasADi loop, metrics and the paper's
conditions.
"""
