"""Wheel-motor identification: the model structures, the nonlinear least-squares fit, its
validation and synthetic drive logs.
"""
